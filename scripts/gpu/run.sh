#!/usr/bin/env bash
# On the offline GPU machine, in the repository root (docs/gpu.md): install the bundle's wheels without an index,
# unpack the ViT weights, render PiCo-Sim on every core, run the method comparison in MINUTES (default 8) and write
# $OUT/run.md (GPU, it/s, wall time, FLOP estimate).
#   BUNDLE=outputs/gpu_bundle OUT=/tmp/out MINUTES=8 bash scripts/gpu/run.sh
set -euo pipefail
START=$(date +%s)
BUNDLE=${BUNDLE:-outputs/gpu_bundle}
OUT=${OUT:-outputs/gpu_run}
MINUTES=${MINUTES:-8}
SITE=${SITE:-/tmp/pico_site}
mkdir -p "$OUT"
[ -d "$BUNDLE/wheels" ] || { echo "error: no $BUNDLE/wheels: build it first (python scripts/gpu/bundle.py build)"; exit 2; }

python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$SITE" \
  --find-links "$BUNDLE/wheels" "$BUNDLE"/wheels/*.whl
export PYTHONPATH="$SITE:$PWD${PYTHONPATH:+:$PYTHONPATH}"
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl WANDB_MODE=disabled PYTHONUNBUFFERED=1
export PICO_LAB_CACHE=${PICO_LAB_CACHE:-/tmp/pico_cache}
vendor=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json  # the driver's EGL, when the loader misses it
if [ -z "${__EGL_VENDOR_LIBRARY_FILENAMES:-}" ] && [ -f "$vendor" ]; then export __EGL_VENDOR_LIBRARY_FILENAMES=$vendor; fi
python3 scripts/gpu/bundle.py unpack --bundle "$BUNDLE" --cache-dir "$PICO_LAB_CACHE"
INSTALLED=$(( $(date +%s) - START ))
exec python3 scripts/gpu/run_comparison.py --out "$OUT" --minutes "$MINUTES" --started "$START" \
  --install-seconds "$INSTALLED"
