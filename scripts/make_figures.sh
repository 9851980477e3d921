#!/usr/bin/env bash
# Make the committed figures in docs/figures/ with the commands below (on the default embedded
# benchmark, generated into the cache on first use). SEG picks the segmenter (default the
# shipped DBLiDARNet; SEG=projection for the geometric baseline, which needs no weights).
#   bash scripts/make_figures.sh            # all three figures, a few minutes on 2 cores
set -euo pipefail
cd "$(dirname "$0")/.."
SEG=${SEG:-dblidarnet}
OUT=docs/figures
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
mkdir -p "$OUT"
dtsbench() { python3 -m dtsbench.cli "$@"; }

# strip.png (the paper's Figure 1: six consecutive scans as range images, rows ground truth /
# segmenter / Bayes filter, wrong points red) and bev.png (the last of them from above).
dtsbench render --sequence 0000 --frames 10:16 --warmup 10 \
  --segmenter "$SEG" --fuser none,bayes --out "$TMP/render"
cp "$TMP/render/strip.png" "$OUT/strip.png"
cp "$TMP/render/bev.png" "$OUT/bev.png"

# consistency.png: per sequence, mIoU (offline, and streaming) and flip rate of every fuser,
# with the gain over no fusion. The streaming clock is simulated from per-stage median times,
# pinned here so that the figure reruns exactly (medians measured on the 2-core development
# machine, one scan at a time, nothing else running); STAGE_MS= overrides them (e.g. with a
# `dtsbench bench --json` file).
case "$SEG" in
  projection) DEFAULT_STAGE_MS=segment=36.3,fuse:none=1.4,fuse:bayes=50.9,fuse:vote=61.7,fuse:ema=54.2 ;;
  dblidarnet) DEFAULT_STAGE_MS=segment=178.4,fuse:none=1.4,fuse:bayes=48.3,fuse:vote=56.6,fuse:ema=50.5 ;;
  *) DEFAULT_STAGE_MS= ;;
esac
STAGE_MS=${STAGE_MS:-$DEFAULT_STAGE_MS}
dtsbench evaluate --segmenter "$SEG" --fuser none,bayes,vote,ema --max-frames 40 \
  --clock stream --latency simulated ${STAGE_MS:+--stage-ms "$STAGE_MS"} --no-progress --figures --out "$TMP/eval"
cp "$TMP/eval/consistency.png" "$OUT/consistency.png"
# the run behind it (command, date, versions, every number drawn): docs/visualising.md's caption
# is written from it by scripts/docs_numbers.py (block figure_consistency)
mkdir -p docs/data
cp "$TMP/eval/results.json" docs/data/consistency_results.json
python3 scripts/docs_numbers.py

# changed.png (docs/predictions.md): the projection baseline's labels on the real SemanticKITTI
# frames of ../shared/data, replayed as a predictions folder through the Bayes filter, drawn as
# the reference of the fused labels: red points are those the filter changed (last scan).
REAL=${REAL:-../shared/data/semantickitti}
if [ -d "$REAL" ]; then
  dtsbench evaluate --data "$REAL" --segmenter projection --fuser none --save-probabilities "$TMP/P" \
    --no-progress --out "$TMP/proj" > /dev/null
  python3 - "$REAL" "$TMP/P" "$OUT/changed.png" <<'PY'
import sys
from dtsbench.datasets.base import open_dataset
from dtsbench.fusers.bayes import BayesFuser
from dtsbench.outputs.plots import figure_bev
from dtsbench.segmenters.predictions import PredictionsSegmenter

data, pred, out = sys.argv[1:]
ds = open_dataset(data)
seg, bayes = PredictionsSegmenter(pred, classes=ds.classes.name), BayesFuser()
seq = ds.sequence(ds.sequences[0])
for i in range(len(seq)):
    scan = seq.frame(i).scan
    probs = seg.predict(scan)
    fused = bayes.update(scan, probs).argmax(axis=1)
figure_bev(scan.points, probs.argmax(axis=1), fused, out, classes=ds.classes,
           names=("projection baseline", "Bayes filter", "changes"), wrong="changed",
           title=f"Where the Bayes filter changed the baseline's labels (SemanticKITTI {seq.id}, scan {len(seq) - 1})")
PY
fi

ls -l "$OUT"/*.png
