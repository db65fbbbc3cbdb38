#!/usr/bin/env bash
# Packaging check: the sdist builds a wheel that works installed outside the checkout.
#
# The sdist comes from setuptools' PEP 517 hook (what `python -m build --sdist` calls) and the
# wheel from the unpacked sdist (as `python -m build` does), so the sdist is shown to hold all
# the wheel needs. The wheel goes into a fresh venv in a temp dir and runs from another
# directory, with no GPG_MUJOCO_TASKS, so only its package data can be found.
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$PWD
build_py=${BUILD_PY:-$repo/.venv/bin/python}  # has setuptools: builds need no download
base_py=${PY:-python3}
start=$SECONDS
work=$(mktemp -d "${TMPDIR:-/tmp}/gpg-wheel-check.XXXXXX")
trap 'rm -rf "$work"' EXIT
unset GPG_MUJOCO_TASKS
export OMP_NUM_THREADS=1 MUJOCO_GL=${MUJOCO_GL:-egl}

"$build_py" -c 'import sys; from setuptools import build_meta as b; b.build_sdist(sys.argv[1])' \
  "$work/dist" >"$work/sdist.log" 2>&1 || { cat "$work/sdist.log"; exit 1; }
sdist=$(ls "$work"/dist/*.tar.gz)
mkdir "$work/src"
tar -xzf "$sdist" -C "$work/src"
"$build_py" -m pip wheel --no-deps --no-build-isolation -w "$work/dist" "$work"/src/gpg_mujoco-*/ \
  >"$work/wheel.log" 2>&1 || { cat "$work/wheel.log"; exit 1; }
wheel=$(ls "$work"/dist/*.whl)

# The wheel holds every module of the package and exactly the shipped files of each policy.
"$build_py" - "$wheel" "$repo" <<'EOF'
import sys
import zipfile
from pathlib import Path

names = set(zipfile.ZipFile(sys.argv[1]).namelist())
repo = Path(sys.argv[2])
want = {p.relative_to(repo).as_posix() for p in (repo / "gpg_mujoco").rglob("*.py")
        if "__pycache__" not in p.parts and "_policies" not in p.parts}
want |= {f"gpg_mujoco/_tasks/{p.name}" for p in (repo / "tasks").glob("*.toml")}
for folder in (repo / "assets" / "policies").glob("*/policy.pt"):
    want |= {f"gpg_mujoco/_policies/{folder.parent.name}/{f}"
             for f in ("policy.pt", "metadata.json", "recipe.toml")
             if (folder.parent / f).is_file()}
missing = sorted(want - names)
extra = sorted(n for n in names - want if ".dist-info/" not in n)
if missing or extra:
    sys.exit(f"wheel content differs from the checkout: missing {missing}, unexpected {extra}")
print(f"wheel {Path(sys.argv[1]).name}: {len(names)} files, "
      f"{Path(sys.argv[1]).stat().st_size / 1e6:.1f} MB")
EOF

# --no-compile: byte-compiling torch's files would be most of the install time.
"$base_py" -m venv "$work/venv"
pip=("$work/venv/bin/pip" install --no-compile)
# torch first, the CPU wheel on disk, so the wheel's torch range pulls no CUDA build.
"${pip[@]}" torch==2.13.0 >"$work/pip.log" 2>&1 && "${pip[@]}" "$wheel" >>"$work/pip.log" 2>&1 \
  || { cat "$work/pip.log"; exit 1; }
echo "built and installed in $((SECONDS - start)) s"

mkdir "$work/run"
cd "$work/run"
bin=$work/venv/bin
"$bin/gpg-mujoco" list >list.txt
grep -q "^disks *single_integrator_5 " list.txt
"$bin/python" - "$repo" <<'EOF'
import sys

import numpy as np

import gpg_mujoco
from gpg_mujoco import demo, suite
from gpg_mujoco.resources import policies_dir
from gpg_mujoco.tasks import tasks_dir

here = sys.argv[1]
for path in (gpg_mujoco.__file__, tasks_dir(), policies_dir(), demo.find_policy()):
    assert here not in str(path), f"{path} is read from the checkout, not the wheel"
env = suite.load("disks", "single_integrator_5")
step = env.reset()
spec = env.action_spec()
step = env.step(np.zeros(spec.shape, spec.dtype))
print(f"suite.load ok: reward {np.asarray(step.reward).sum():.3f}; demo policy "
      f"{demo.find_policy().name}")
EOF
"$bin/gpg-mujoco" evaluate --policy single_integrator_5 --episodes 2 --batch-size 2 \
  2>evaluate.err || { cat evaluate.err; exit 1; }
policy=$("$bin/python" -c \
  'from gpg_mujoco.resources import policies_dir; print(policies_dir() / "single_integrator_5")')
"$bin/gpg-mujoco" render --task disks/single_integrator_5 --policy "$policy" --steps 4 \
  --size 64x64 --out render.gif --quiet
test -s render.gif
echo "wheel check passed in $((SECONDS - start)) s"
