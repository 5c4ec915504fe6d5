#!/usr/bin/env bash
# Run the paper's example end to end (distributed run, bag, analysis, plots): scripts/setup.sh (fast when nothing
# changed), then scripts/run_example.py with the venv python. Arguments go to run_example.py, e.g.
#   bash scripts/run_example.sh                                  # both paper configs -> out/
#   bash scripts/run_example.sh --config configs/paper_fixed.yaml --T 30 --out /tmp/out
#   bash scripts/run_example.sh --config configs/paper_switching.yaml --ms-runs 200
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

bash "$ROOT/scripts/setup.sh"
# shellcheck disable=SC1091
source "$ROOT/scripts/env.sh"
export MPLBACKEND="${MPLBACKEND:-Agg}"

cd "$ROOT"
exec python "$ROOT/scripts/run_example.py" "$@"
