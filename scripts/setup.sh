#!/usr/bin/env bash
# Set up dtsbench on a fresh Debian machine: system packages, the CPU torch wheel, then the
# project (editable) with its test, ROS, viewer, scale, tune and docs extras. Idempotent: a second run installs
# nothing new. pip prints what it does as it goes, and `dtsbench kernels` a line per kernel compiled.
set -euo pipefail
cd "$(dirname "$0")/.."
# `busy CMD...`: run CMD with a line every 8 s while it runs, so that a step that prints nothing
# for long (apt-get, pip unpacking and installing the wheels) is never a silent wait
busy() {
  local start=$SECONDS
  local what="$*"
  ( while sleep 8; do echo "setup.sh: still running ${what:0:70} ($((SECONDS - start)) s)"; done ) &
  local beat=$!
  local rc=0
  "$@" || rc=$?
  kill "$beat" 2>/dev/null; wait "$beat" 2>/dev/null || true
  return "$rc"
}
if ! ldconfig -p 2>/dev/null | grep -q libusb-1.0; then
  # open3d imports only with libusb-1.0 present
  if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
  busy $SUDO apt-get update -qq
  busy $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null
fi
PY=${PYTHON:-python3}
# The CPU wheel first: a bare torch requirement would pull a multi-GB CUDA build.
if ! "$PY" -c "import torch" 2>/dev/null; then
  busy "$PY" -m pip install --progress-bar on torch==2.13.0
fi
# ros, viewer, scale and tune: the ROS bag reader, the Rerun recordings, Ray (evaluate --workers)
# and Ray Tune (dtsbench sweep),
# which the tests exercise; docs: mkdocs, Material and mkdocstrings (CI builds the site)
# editable_mode=compat: a path entry, not an import hook, so that a folder named dtsbench in the
# working directory (the clone's parent) cannot shadow the package as an empty namespace package
busy "$PY" -m pip install --progress-bar on -e ".[dev,ros,viewer,scale,tune,docs]" --config-settings editable_mode=compat
# numba's on-disk cache of dtsbench's compiled kernels, so that the first evaluation does not
# pause to compile them (about a minute; a no-op when they are cached)
"$PY" -m dtsbench.cli kernels
