#!/usr/bin/env bash
# Set up a fresh machine for fincontroller: Debian packages (socat for the serial-over-pty
# CAN transport), a virtual environment in .venv and the package with its test extra.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! command -v socat >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && apt-get install -y -qq socat >/dev/null
  else
    sudo apt-get update -qq && sudo apt-get install -y -qq socat >/dev/null
  fi
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
.venv/bin/python -m pip install -q -e '.[test]'
