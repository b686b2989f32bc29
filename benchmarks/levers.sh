#!/usr/bin/env bash
# The default preset's levers, one at a time, on the ideal seed maze: 10 seeds each, every run
# trained 5,000 moves with --keep-going (bench_solve's stability group). About 10 minutes on
# 2 cores.   bash benchmarks/levers.sh
set -euo pipefail
cd "$(dirname "$0")"
run() {
  echo "== $1"
  shift
  python bench_solve.py --seeds 0 --tutorial-seeds 0 --sb3-seeds 0 --stability-seeds 10 \
    --stability-moves 5000 "$@" 2>/dev/null | grep '^stability'
}
run "the default preset"
run "acting with the online weights (--policy-average none)" --set policy_average=none
run "epsilon decaying to 0.1 (--epsilon-end 0.1)" --set epsilon_end=0.1
run "gamma 0.99 (--gamma 0.99)" --set gamma=0.99
run "the normalised (row, col) input (--obs xy)" --set obs=xy
