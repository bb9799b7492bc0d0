# Sourced by scripts/*.sh: create (once) and activate .venv, install torch 2.13.0 first, then the package.
# Usage: . scripts/_env.sh [extra]   (extra: test, bench, ...)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
. .venv/bin/activate
export PIP_DISABLE_PIP_VERSION_CHECK=1
# torch first: a bare "torch" requirement could pull a multi-GB CUDA build
python -c "import torch, sys; sys.exit(0 if torch.__version__.startswith('2.13.0') else 1)" 2>/dev/null \
  || python -m pip install -q "torch==2.13.0"
EXTRA=${1:-}
if [ -n "$EXTRA" ]; then SPEC=".[$EXTRA]"; else SPEC="."; fi
python -m pip install -q -e "$SPEC"
