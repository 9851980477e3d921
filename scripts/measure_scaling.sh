#!/usr/bin/env bash
# The figures of docs/scaling.md on THIS machine, each measured side by side in one run, written
# with date, machine and load: docs/data/scaling.json (bench --workers 1,2 on the embedded test
# split, every scan, none+bayes; identical IoUs checked) and docs/data/contention.json (the
# in-process plans' per-scan times quiet / with a competing 2-thread CPU-bound job / quiet again).
# Refuses to measure when the 1-minute load is above MAX_LOAD (default 0.3 per core): a figure
# taken on a busy machine is not comparable. FORCE=1 measures anyway (the load is recorded).
set -euo pipefail
cd "$(dirname "$0")/.."
cores=$(python3 -c "import os; print(len(os.sched_getaffinity(0)))")
max=${MAX_LOAD:-$(python3 -c "print(0.3 * $cores)")}
load=$(cut -d' ' -f1 /proc/loadavg)
if [ "${FORCE:-0}" != 1 ] && python3 -c "import sys; sys.exit(0 if $load > $max else 1)"; then
  echo "measure_scaling: load $load > $max on $cores cores: not measuring (FORCE=1 to measure anyway)" >&2
  exit 3
fi
python3 -m dtsbench.cli kernels
python3 -m dtsbench.cli bench --workers 1,2 --max-frames 100 --fuser none,bayes --no-progress --save docs/data/scaling.json
python3 scripts/bench_contention.py --frames 30 --threads 2 --out docs/data/contention.json --fuser none,bayes
