#!/usr/bin/env bash
# Set up a fresh machine for fincontroller: Debian packages (socat for the serial-over-pty
# CAN transport, python3-venv where the system Python lacks it), a virtual environment in
# .venv and the package with its test extra.
set -euo pipefail
cd "$(dirname "$0")/.."

export DEBIAN_FRONTEND=noninteractive
apt_install() {  # apt_install PACKAGE...: as root, or through sudo when it needs no password
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && apt-get install -y -qq "$@" >/dev/null
  elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
    sudo -n env DEBIAN_FRONTEND=noninteractive apt-get update -qq &&
      sudo -n env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "$@" >/dev/null
  else
    echo "setup.sh: please install these Debian packages (as root): $*" >&2
    exit 1
  fi
}

if ! command -v socat >/dev/null 2>&1; then
  apt_install socat
fi

PY=${PYTHON:-python3}
if ! "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
  echo "setup.sh: fincontroller needs Python 3.11 or newer; $PY is $("$PY" -V 2>&1 || echo missing)" \
    "(set PYTHON=/path/to/python3.11 to choose another)" >&2
  exit 1
fi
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
# a newer pip where the index is reachable; offline, the venv's own (ensurepip) pip has to do
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 ||
  echo "setup.sh: pip not upgraded (no package index?); using $(.venv/bin/python -m pip -V)" >&2
.venv/bin/python -m pip install -q -e '.[test]'
