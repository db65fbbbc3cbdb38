# One command per job; each creates .venv and installs what it needs first.
# torch is pinned to the CPU wheel (2.13.0) so no CUDA wheels are downloaded.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: setup demo stills test wheel-check lint bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet torch==2.13.0
	$(BIN)/pip install --quiet -e '.[test,ray,rvo3d,torchrl,benchmarl]'
	# RVO2's binding, to cross-check our ORCA; --no-deps skips a heavy dependency it never imports
	$(BIN)/pip install --quiet --no-deps 'pyrvo>=0.4.3'
	# BenchMARL, for tests/test_benchmarl.py; --no-deps keeps torch and torchrl (pyproject.toml)
	$(BIN)/pip install --quiet --no-deps 'benchmarl==1.5.2'
	touch $(STAMP)

setup: $(STAMP)

demo: $(STAMP)
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(BIN)/gpg-mujoco demo

# The README's stills: the demo's last frames, copied on purpose (the demo never writes them).
stills: demo
	cp videos/block_to_word.png videos/line_to_circle.png videos/quadrotors_cube.png \
		videos/quadrotors_word_w.png docs/images/

test: $(STAMP)
	$(BIN)/ruff check .
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(BIN)/python -m pytest

# The built sdist and wheel, installed in a fresh venv outside the checkout (.ci/wheel_check.sh).
wheel-check: $(STAMP)
	BUILD_PY=$(CURDIR)/$(BIN)/python PY=$(PY) bash .ci/wheel_check.sh

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_world.py
	$(BIN)/python benchmarks/bench_step.py
	$(BIN)/python benchmarks/bench_vo.py
	$(BIN)/python benchmarks/bench_training.py
	$(BIN)/python benchmarks/bench_claims.py --ns 100 1000 --threads 1 2

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
