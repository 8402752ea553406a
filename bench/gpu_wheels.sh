#!/usr/bin/env bash
# Run HERE (with network), from the repository root: fetch the wheels bench/gpu.sh installs on
# a GPU machine that has no network (Python 3.12, x86-64). What that machine's image already
# holds (numpy, scipy, scikit-image, opencv-python-headless, pillow, tqdm, click) is not fetched.
# usd-core is left out (about 30 MB: over the 64 MiB a device call carries); the GPU run writes
# strands.npz, HAIR and PLY only.
set -euo pipefail
cd "$(dirname "$0")/.."
grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo '/.whl/' >> .git/info/exclude
mkdir -p .whl
plat=(--platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64
      --platform manylinux2014_x86_64 --platform manylinux_2_24_x86_64 --platform manylinux_2_31_x86_64
      --platform manylinux_2_34_x86_64 --platform manylinux_2_35_x86_64 --platform manylinux1_x86_64)
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    "${plat[@]}" -d .whl pyopencl pytools platformdirs siphash24 trimesh embreex OpenEXR rtree
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 -d .whl \
    "${plat[@]}" --platform any typing_extensions
du -sh .whl && ls .whl
