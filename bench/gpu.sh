#!/usr/bin/env bash
# GPU check and timings on a machine with an NVIDIA GPU and no network. From the repository
# root, with the wheels of bench/gpu_wheels.sh in .whl/:   bash bench/gpu.sh [OUTDIR]
#  1. installs the carried wheels (no index) and hairocl itself, without dependencies;
#  2. finds NVIDIA's OpenCL driver (libnvidia-opencl.so.1); when no ICD file registers it,
#     writes one (and one for the PoCL that pyopencl's wheel carries) into a temporary folder
#     named by OCL_ICD_VENDORS;
#  3. checks that the GPU's results match PoCL's on a small capture (bench/gpu_check.py);
#  4. times the paper-scale reconstruction and 100,000 hairs x 30 frames of growth.
# Everything lands in OUTDIR (default $OUT, else bench/gpu-out): gpu.json and the logs.
set -uo pipefail
cd "$(dirname "$0")/.."
DEST=${1:-${OUT:-bench/gpu-out}}
mkdir -p "$DEST"
exec > >(tee "$DEST/gpu.log") 2>&1
export PYTHONUNBUFFERED=1
site=/tmp/hairocl-site
if ls .whl/*.whl >/dev/null 2>&1; then
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
        --target "$site" .whl/*.whl || { echo "gpu.sh: installing .whl/ failed"; exit 3; }
fi
export PYTHONPATH="$site:$PWD${PYTHONPATH:+:$PYTHONPATH}"
python3 -c "import pyopencl" || { echo "gpu.sh: pyopencl missing (run bench/gpu_wheels.sh here first)"; exit 3; }

lib=$(ldconfig -p 2>/dev/null | awk '/libnvidia-opencl\.so\.1/ {print $NF; exit}')
if [ -z "$lib" ]; then
    for d in /usr/local/nvidia/lib64 /usr/local/nvidia/lib /usr/lib/x86_64-linux-gnu /usr/lib64 /usr/lib; do
        if [ -e "$d/libnvidia-opencl.so.1" ]; then lib="$d/libnvidia-opencl.so.1"; break; fi
    done
fi
echo "NVIDIA OpenCL driver: ${lib:-not found}"
if [ -n "$lib" ] && ! grep -qs libnvidia-opencl /etc/OpenCL/vendors/*.icd "${OCL_ICD_VENDORS:-/nonexistent}"/*.icd; then
    vend=$(mktemp -d /tmp/hairocl-icd.XXXX)
    echo "$lib" > "$vend/nvidia.icd"
    pocl=$(python3 -c "import pathlib, pyopencl; p = sorted((pathlib.Path(pyopencl.__file__).parent / '.libs').glob('libpocl*.so*')); print(p[0] if p else '')")
    [ -n "$pocl" ] && echo "$pocl" > "$vend/pocl.icd"
    export OCL_ICD_VENDORS="$vend"
    echo "wrote $vend/nvidia.icd${pocl:+ and pocl.icd}; OCL_ICD_VENDORS=$vend"
fi
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader || true
python3 -m hairocl.cli devices --check
timeout 540 python3 bench/gpu_check.py "$DEST"
echo "gpu.sh: exit $?"
