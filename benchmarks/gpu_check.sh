#!/usr/bin/env bash
# The prepared GPU check (docs/benchmarks.md), bounded to 8 minutes on one CUDA GPU.
#   bash benchmarks/gpu_check.sh [gpu_check.py options]
# The lent machines have torch but neither Mitsuba nor trimesh, and no internet: wheels carried
# into wheels/ (e.g. `pip download --python-version 3.12 --only-binary=:all: mitsuba drjit trimesh
# -d wheels`, in separate calls when over the carry limit) are installed offline first; without
# them the render part is skipped and says so.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if compgen -G "wheels/*.whl" > /dev/null; then
  "$PY" -m pip install --no-index --no-deps --quiet wheels/*.whl
fi
exec timeout 480 "$PY" benchmarks/gpu_check.py "$@"
