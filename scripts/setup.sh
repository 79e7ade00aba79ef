#!/usr/bin/env bash
# Set up a fresh machine for fincontroller: Debian packages (socat for the serial-over-pty
# CAN transport, python3-venv where the system Python lacks it), a virtual environment in
# .venv and the package with its test extra.
set -euo pipefail
cd "$(dirname "$0")/.."

apt_install() {  # apt_install PACKAGE...: as root, or through sudo when there is one
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && apt-get install -y -qq "$@" >/dev/null
  elif command -v sudo >/dev/null 2>&1; then
    sudo apt-get update -qq && sudo apt-get install -y -qq "$@" >/dev/null
  else
    echo "setup.sh: please install these Debian packages (as root): $*" >&2
    exit 1
  fi
}

if ! command -v socat >/dev/null 2>&1; then
  apt_install socat
fi

PY=${PYTHON:-python3}
# Debian's python3 has venv without ensurepip unless python3-venv is installed; such a venv
# has no pip (and a failed first attempt leaves one behind: it is made again below)
if ! "$PY" -m ensurepip --version >/dev/null 2>&1; then
  apt_install python3-venv
fi
if [ -x .venv/bin/python ] && ! .venv/bin/python -m pip --version >/dev/null 2>&1; then
  rm -rf .venv
fi
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip >/dev/null
.venv/bin/python -m pip install -q -e '.[test]'
