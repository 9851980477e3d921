#!/usr/bin/env bash
# Regenerate every measured number of README.md and docs/*.md from the JSON files the commands
# wrote (scripts/docs_numbers.py), then build the site (the CLI reference is rendered from the
# typer app by the MkDocs hook scripts/mkdocs_hooks.py).
#   bash scripts/make_docs.sh            # rewrite the numbers blocks, mkdocs build --strict
#   FIGURES=1 bash scripts/make_docs.sh  # also remake docs/figures/*.png (scripts/make_figures.sh:
#                                        # runs the agent on the embedded benchmark, minutes)
#   FIRST_RUN=1 bash scripts/make_docs.sh  # also time the main job on empty caches
#                                        # (scripts/bench_first_run.py -> docs/data/first_run.json, minutes)
# The JSONs themselves are made by the commands named in each block's stamp (dtsbench evaluate
# --out baselines/results/..., scripts/measure_scaling.sh, scripts/bench_first_run.py); rerun
# those first to measure again.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ "${FIGURES:-0}" = 1 ]; then bash scripts/make_figures.sh; fi
if [ "${FIRST_RUN:-0}" = 1 ]; then python3 scripts/bench_first_run.py; fi
python3 scripts/docs_numbers.py
mkdocs build --strict --quiet
echo "make_docs: site/ built"
