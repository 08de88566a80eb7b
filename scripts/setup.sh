#!/usr/bin/env bash
# Set up prefnav in ./.venv: the project (editable) and, by default, what its tests need.
# The README, .ci/run and the Dockerfile all install through this one script.
#
#   bash scripts/setup.sh                 project + test extra
#   bash scripts/setup.sh --system-deps   also Debian's chromium and postgresql (browser and
#                                         PostgreSQL tests; needs root or sudo)
#   bash scripts/setup.sh --extras=postgres   project + the given extras only (the container)
set -euo pipefail
cd "$(dirname "$0")/.."

extras="test"
system_deps=0
for arg in "$@"; do
  case "$arg" in
    --system-deps) system_deps=1 ;;
    --extras=*) extras="${arg#--extras=}" ;;
    *) echo "setup.sh: unknown option '$arg' (use --system-deps or --extras=LIST)" >&2; exit 2 ;;
  esac
done

if [ "$system_deps" = 1 ]; then
  sudo=""
  [ "$(id -u)" = 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq chromium postgresql >/dev/null
fi

python="${PYTHON:-python3.11}"
command -v "$python" >/dev/null 2>&1 || python=python3
[ -x .venv/bin/python ] || "$python" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch first and pinned: the CPU build. On the dev machines pip finds it on local disk; in the
# container TORCH_INDEX_URL points at PyTorch's CPU wheel index (PyPI's is a multi-GB CUDA build).
if [ -n "${TORCH_INDEX_URL:-}" ]; then
  .venv/bin/pip install -q "torch==2.13.0" --index-url "$TORCH_INDEX_URL" --extra-index-url https://pypi.org/simple
else
  .venv/bin/pip install -q "torch==2.13.0"
fi
.venv/bin/pip install -q -e ".${extras:+[$extras]}"
echo "prefnav is set up in .venv ($(.venv/bin/python -c 'import torch; print("torch", torch.__version__)'))"
