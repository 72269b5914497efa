#!/usr/bin/env bash
# Every GPU measurement in one command, within 8 minutes: the cuda and wgpu backends on the bowl
# and a random fill at 256^3, 512^3 and 1024^3 (the bowl at 2048^3 where memory allows), each
# beside a device-to-device copy of the same bytes, and the cpu backend at 256^3; then sparse
# stepping on wgpu against every block stepped at 128^3 (benchmarks/engine.py).
#
#   bash benchmarks/gpu.sh [RESULTS_FILE]        # default: $OUT/gpu.txt, or ./gpu.txt
#   GPU_BENCH_ARGS="--sizes 64 --large --cpu-sizes 64 --seconds 0.2" bash benchmarks/gpu.sh
#
# It needs numpy, numba and numba-cuda (present on the GPU machines) and wgpu-py with a Vulkan
# loader. A machine without network gets wgpu carried along, prepared once with network:
#   pip download --only-binary=:all: -d .wheels wgpu cffi pycparser sniffio
#   mkdir -p .gl && (cd .gl && apt-get download libvulkan1)
# and run with both folders carried: .wheels is installed from, .gl unpacked, when missing.
set -euo pipefail
cd "$(dirname "$0")/.."
results="${1:-${OUT:-.}/gpu.txt}"

if ! python3 -c "import wgpu" 2>/dev/null; then
    python3 -m pip install --quiet --no-index --find-links .wheels wgpu
fi
if ! ldconfig -p | grep -q libvulkan.so.1 && [ -d .gl ]; then
    for f in .gl/*.deb; do dpkg -x "$f" /; done
    ldconfig
fi
nvidia_icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
if [ -z "${VK_DRIVER_FILES:-}" ] && [ -f "$nvidia_icd" ]; then
    export VK_DRIVER_FILES="$nvidia_icd"
fi
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$(mktemp -d)}"
chmod 700 "$XDG_RUNTIME_DIR"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null || true

# shellcheck disable=SC2086
PYTHONPATH=src${PYTHONPATH:+:$PYTHONPATH} timeout 400 \
    python3 benchmarks/gpu.py --out "$results" ${GPU_BENCH_ARGS:-}
PYTHONPATH=src${PYTHONPATH:+:$PYTHONPATH} timeout 70 \
    python3 benchmarks/engine.py --sizes --sparse-size 128 --sparse-backends wgpu --repeats 2 \
    | tee -a "$results" || true
