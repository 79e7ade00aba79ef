#!/usr/bin/env bash
# Set up (idempotent) and run the whole test suite: lint, format check, pytest (HIL included).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/pytest -q "$@"
