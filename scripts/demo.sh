#!/usr/bin/env bash
# Set up (idempotent) and run the demo. With the HIL demo available (plant, daemon and CCU
# over CAN in real time) that is what runs; the offline Table 2 comparison runs in any case.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
if .venv/bin/fin-hil --help | grep -q ' demo '; then
  .venv/bin/fin-hil demo "$@"
fi
.venv/bin/fin-hil table2 --plot-dir out/table2
