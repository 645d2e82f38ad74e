#!/usr/bin/env bash
# The small documented run of benchmarks/real_small.md: train on the shared Argoverse 2 scenario and
# two sensor logs, validate on the third log, evaluate the model and both baselines.
#
#   benchmarks/real_small.sh [OUT]          (default OUT=/tmp/mmtp-real-small; data from MMTP_ARGOVERSE2_DIR,
#                                            else ../shared/data/argoverse2 relative to the repository)
# Sizes: the named configuration real_small (`mmtp params --config real_small`: the paper's windows 20/30,
# K = 6, 20 lanes, a 67k-parameter model).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${MMTP_ARGOVERSE2_DIR:-../shared/data/argoverse2}
OUT=${1:-/tmp/mmtp-real-small}
CONFIG=real_small
SCENARIO=$DATA/scenarios/0a1e6f0a-1817-4a98-b02e-db8c9327d151
LOG_A=$DATA/sensor_logs/3b3570b4-7b0b-3268-a571-b0889dbf40b6
LOG_B=$DATA/sensor_logs/7fab2350-7eaf-3b7e-a39d-6937a4c1bede
LOG_VAL=$DATA/sensor_logs/adcf7d18-0510-35b0-a2fa-b4cea13a6d76
MMTP=${MMTP:-mmtp}  # the command line; with the venv active, `mmtp`
START=$(date +%s)
# --threads 1: one torch thread is deterministic from run to run, and on this shared 2-core machine it
# trained 30 times faster than two threads (346 against 11 samples/s), which fought the other jobs.
# every eligible target at every 2nd step of the scenario and of each log
$MMTP scenes encode "$SCENARIO" "$OUT/cache/scenario" --config $CONFIG --targets all --steps all --stride 2 --no-progress
$MMTP scenes encode "$LOG_A" "$OUT/cache/log_a" --config $CONFIG --stride 2 --no-progress
$MMTP scenes encode "$LOG_B" "$OUT/cache/log_b" --config $CONFIG --stride 2 --no-progress
$MMTP scenes encode "$LOG_VAL" "$OUT/cache/log_val" --config $CONFIG --stride 2 --no-progress
$MMTP train --train "$OUT/cache/scenario" "$OUT/cache/log_a" "$OUT/cache/log_b" --val "$OUT/cache/log_val" \
    --config $CONFIG --epochs 12 --batch-size 32 --lr 1e-3 --lr-halving-epochs 4 --threads 1 --no-progress \
    --out "$OUT/run" --plot
$MMTP evaluate "$OUT/run/best.pt" "$OUT/cache/log_val" --train "$OUT/cache/scenario" "$OUT/cache/log_a" \
    "$OUT/cache/log_b" --convention both --no-progress | tee "$OUT/evaluate.txt"
$MMTP evaluate "$OUT/run/best.pt" "$OUT/cache/log_val" --train "$OUT/cache/scenario" "$OUT/cache/log_a" \
    "$OUT/cache/log_b" --convention both --no-progress --json > "$OUT/evaluate.json"
echo "wall: $(( $(date +%s) - START )) s"
