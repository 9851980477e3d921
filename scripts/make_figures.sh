#!/usr/bin/env bash
# Make the committed figures in docs/figures/ with the commands below (on the embedded sim-v1
# benchmark, generated into the cache on first use). SEG picks the segmenter (default the
# geometric projection baseline, which needs no weights; SEG=dblidarnet once weights ship).
#   bash scripts/make_figures.sh            # all three figures, a few minutes on 2 cores
set -euo pipefail
cd "$(dirname "$0")/.."
SEG=${SEG:-projection}
OUT=docs/figures
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
mkdir -p "$OUT"
dtsbench() { python3 -m dtsbench.cli "$@"; }

# strip.png (the paper's Figure 1: six consecutive scans as range images, rows ground truth /
# segmenter / Bayes filter, wrong points red) and bev.png (the last of them from above).
dtsbench render --benchmark sim-v1 --sequence 0000 --frames 10:16 --warmup 10 \
  --segmenter "$SEG" --fuser none,bayes --out "$TMP/render"
cp "$TMP/render/strip.png" "$OUT/strip.png"
cp "$TMP/render/bev.png" "$OUT/bev.png"

# consistency.png: per sequence, mIoU (offline, and streaming at the measured speed of this
# machine) and flip rate of every fuser, with the gain over no fusion.
dtsbench evaluate --benchmark sim-v1 --segmenter "$SEG" --fuser none,bayes,vote,ema \
  --clock stream --latency simulated --max-frames 40 --no-progress --figures --out "$TMP/eval"
cp "$TMP/eval/consistency.png" "$OUT/consistency.png"

ls -l "$OUT"/*.png
