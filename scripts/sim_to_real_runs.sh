#!/usr/bin/env bash
# The evaluations behind the model card's sim-to-real table (scripts/weights_table.py reads them):
# the DBLiDARNet weights (sim-v2 only; sim-v4 + real pseudo-labels; sim-v2 + sim-v4 + real pseudo-labels) and the projection baseline, with and without the Bayes
# filter, on sim-v2 test, sim-v4 test and the real SemanticKITTI frames in ../shared/data.
# Each run is an ordinary, resumable `dtsbench evaluate` into baselines/results/<name>/.
set -euo pipefail
cd "$(dirname "$0")/.."
R=baselines/results
OLD=baselines/weights/dblidarnet-sim-v2-kitti-tracking.pt
NEW=baselines/weights/candidates/dblidarnet-sim-v4-real-pseudo.pt
MIX=${MIX:-baselines/weights/candidates/dblidarnet-sim-v2v4-real-pseudo.pt}
SK=../shared/data/semantickitti
run() { local out=$1; shift; dtsbench evaluate "$@" --fuser none,bayes --out "$R/$out" --no-progress; }
run real-sk_dblidarnet-v2     --data "$SK" --segmenter dblidarnet --weights "$OLD" --segmenter-opt threads=1
run real-sk_dblidarnet-v4real --data "$SK" --segmenter dblidarnet --weights "$NEW" --segmenter-opt threads=1
run real-sk_projection        --data "$SK" --segmenter projection
run sim-v2_dblidarnet-v4real  --benchmark sim-v2 --segmenter dblidarnet --weights "$NEW" --segmenter-opt threads=1
run sim-v4_dblidarnet-v4real  --benchmark sim-v4 --segmenter dblidarnet --weights "$NEW" --segmenter-opt threads=1
run sim-v4_dblidarnet-v2      --benchmark sim-v4 --segmenter dblidarnet --weights "$OLD" --segmenter-opt threads=1
run sim-v4_projection         --benchmark sim-v4 --segmenter projection
run real-sk_dblidarnet-mix    --data "$SK" --segmenter dblidarnet --weights "$MIX"
run sim-v2_dblidarnet-mix     --benchmark sim-v2 --segmenter dblidarnet --weights "$MIX"
run sim-v4_dblidarnet-mix     --benchmark sim-v4 --segmenter dblidarnet --weights "$MIX"
# the newest candidate (sim-v2 + real pseudo-labels + real masks, fine-tuned from the -v2v4-real-masks file)
V2R=baselines/weights/candidates/dblidarnet-sim-v2-real-masks.pt
run real-sk_dblidarnet-v2real --data "$SK" --segmenter dblidarnet --weights "$V2R"
run sim-v2_dblidarnet-v2real  --benchmark sim-v2 --segmenter dblidarnet --weights "$V2R"
run sim-v4_dblidarnet-v2real  --benchmark sim-v4 --segmenter dblidarnet --weights "$V2R"
# test-time adaptation of the BatchNorm statistics over the stream (adapt=bn), no fuser
none() { local out=$1; shift; dtsbench evaluate "$@" --fuser none --workers 1 --out "$R/$out" --no-progress; }
none real-sk_dblidarnet-v2-adaptbn-p4  --data "$SK" --segmenter dblidarnet --weights "$OLD" --segmenter-opt adapt=bn --segmenter-opt adapt_prior=4
none real-sk_dblidarnet-mix-adaptbn-p0 --data "$SK" --segmenter dblidarnet --weights "$MIX" --segmenter-opt adapt=bn --segmenter-opt adapt_prior=0
none real-sk_dblidarnet-mix-adaptbn-p4 --data "$SK" --segmenter dblidarnet --weights "$MIX" --segmenter-opt adapt=bn --segmenter-opt adapt_prior=4
# the earlier full-turn mode (one pass over a 360-degree panorama, coverage=panorama) on the real
# frames, for comparison with the default (the checkpoint's own view of 8 turned copies of the scan)
run real-sk_dblidarnet-v2-panorama  --data "$SK" --segmenter dblidarnet --weights "$OLD" --segmenter-opt coverage=panorama
run real-sk_dblidarnet-mix-panorama --data "$SK" --segmenter dblidarnet --weights "$MIX" --segmenter-opt coverage=panorama
# the shipped weights since 2026-12-21 (round 6's pick of the val-split rule, docs/training.md):
# sim-v2 test is the main job's run, baselines/results/dblidarnet; sim-v2 with the earlier weights is
# baselines/results/dblidarnet-sim-v2-only (the main job's run while they were the default), the
# projection baseline baselines/results/fusers_projection (scripts/make_figures.sh, results_page.py)
run real-sk_dblidarnet-default --data "$SK" --segmenter dblidarnet --segmenter-opt threads=1 --workers 1
run sim-v4_dblidarnet-default  --benchmark sim-v4 --segmenter dblidarnet --segmenter-opt threads=1 --workers 1
python3 scripts/weights_table.py --json docs/data/weights_table.json
