#!/usr/bin/env bash
# Installs gal-ppl into ./.venv on a fresh Debian machine (idempotent: a second run is quick).
#  1. the Debian package libusb-1.0-0, without which `import open3d` fails;
#  2. torch==2.13.0 first, so pip takes the CPU wheel and not a multi-GB CUDA build;
#  3. the package itself, editable, with the dev extras (pytest, hypothesis).
set -euo pipefail
cd "$(dirname "$0")/.."

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
# pip's notes about this machine's local wheel folders are noise; its errors are not (pipefail)
pip_install() {
  .venv/bin/python -m pip install -q --disable-pip-version-check "$@" 2>&1 \
    | { grep -v "^WARNING: Location" || true; }
}
if ! .venv/bin/python -c 'import torch, sys; sys.exit(0 if torch.__version__.startswith("2.13.0") else 1)' 2>/dev/null; then
  pip_install torch==2.13.0
fi
pip_install -e '.[dev]'
.venv/bin/python -c 'import gal_ppl, torch, pyro, open3d, safetensors' \
  || { echo "install.sh: the environment does not import; see the messages above" >&2; exit 1; }
echo "gal-ppl installed in .venv (run .venv/bin/gal --help)"
