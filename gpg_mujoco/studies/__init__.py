"""The paper's studies (`paper`), zero-shot transfer (`transfer`) and the fixed benchmark
protocol (`benchmark`)."""
