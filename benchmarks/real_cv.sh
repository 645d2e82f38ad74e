#!/usr/bin/env bash
# Leave-one-source-out cross-validation on the shared real Argoverse 2 data (benchmarks/real_cv.md):
# each of the four sources (the scenario and the three sensor logs) held out in turn, the model trained
# on the other three with three seeds, scored on the held-out one beside both baselines.
#
#   benchmarks/real_cv.sh [OUT] [extra flags of `python -m mmtp.benchmarks.real_cv`]
#       (default OUT=/tmp/mmtp-real-cv; data from MMTP_ARGOVERSE2_DIR, else ../shared/data/argoverse2
#        relative to the repository). Resumable: rerun the same command after an interruption.
#
# Settings and why (real_cv.md has the measurements):
#   --config real_small     67k parameters, the paper's windows, no dropout (dropout 0.1 underfits this data)
#   --stride 2              every eligible target at every 2nd step: at a fixed budget, more epochs over
#                           fewer, less correlated samples
#   --epochs 8, --lr 1e-3 halved every 3 epochs, batch 32: about 2.5 CPU-minutes per run
#   --ema-decay 0.995       the weights' moving average over about the last epoch's steps: the served
#                           weights, with no checkpoint picked on the held-out source
#   --temperature 0.1       soft targets softmax(-FDE / 0.1 m): the score head learns which mode is best
#   uniform order, one torch thread (deterministic on one machine), seeds 0 1 2
set -euo pipefail
cd "$(dirname "$0")/.."
export MMTP_ARGOVERSE2_DIR=${MMTP_ARGOVERSE2_DIR:-../shared/data/argoverse2}
OUT=${1:-/tmp/mmtp-real-cv}
shift || true
START=$(date +%s)
python -m mmtp.benchmarks.real_cv "$OUT" --seeds 0 1 2 --config real_small --stride 2 --epochs 8 --batch-size 32 \
    --lr 1e-3 --lr-halving-epochs 3 --ema-decay 0.995 --temperature 0.1 "$@"
echo "wall: $(( $(date +%s) - START )) s"
