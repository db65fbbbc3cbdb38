"""gpg-mujoco: MuJoCo benchmark suite and reference implementation of Graph Policy Gradients.

The package picks a headless GL backend before anything imports MuJoCo's renderer, unless the
user chose one: EGL works on CPU-only machines (Mesa llvmpipe) and on GPUs.
"""

import os as _os

_os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
