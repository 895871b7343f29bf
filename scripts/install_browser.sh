#!/usr/bin/env bash
# Installs Debian's chromium for the end-to-end browser test of `gal serve`
# (tests/test_serve_browser.py drives it with Playwright). Idempotent: does nothing when a
# chromium is already on PATH. Needs root or sudo for apt-get; never downloads a browser itself.
set -euo pipefail
if [ "${1:-}" = "--help" ] || [ "${1:-}" = "-h" ]; then
  echo "usage: bash scripts/install_browser.sh   (installs the Debian package chromium when missing)"
  exit 0
fi
if command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1; then
  echo "install_browser.sh: chromium is already installed ($(command -v chromium || command -v chromium-browser))"
  exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
  echo "install_browser.sh: no apt-get here; install chromium yourself (the browser test skips without it)" >&2
  exit 0
fi
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null
echo "install_browser.sh: installed $(command -v chromium)"
