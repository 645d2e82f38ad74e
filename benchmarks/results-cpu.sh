#!/bin/sh
# Regenerates benchmarks/results-cpu.json: the full `mmtp bench` (every part, 2 threads: the
# machine's CPUs) with each target's "before", the base code's figures timed alternately with
# this code's in the same run (`--baseline`). Run it from the repository root, on an idle
# machine (check `uptime`: other jobs slow two-thread runs several times over), with the
# shared Argoverse 2 samples next to the repository or at $MMTP_ARGOVERSE2_DIR.
#
#     sh benchmarks/results-cpu.sh            (extra arguments go to `mmtp bench`)
set -e
# main at the start of the performance work (the production model at 13.9 ms per sample,
# slower than its ONNX export): the "before" of every target
BASE=eb2686b
export MMTP_ARGOVERSE2_DIR="${MMTP_ARGOVERSE2_DIR:-../shared/data/argoverse2}"
exec mmtp bench --baseline "$BASE" --part-timeout 600 --json benchmarks/results-cpu.json "$@"
