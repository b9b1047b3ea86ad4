#!/usr/bin/env bash
# Set up everything the test suite needs on a fresh Debian machine (Python 3.11+), then run it.
# Usage: bash scripts/test.sh [pytest args...]
set -euo pipefail
cd "$(dirname "$0")/.."

# Headless Chromium for the GUI's browser tests (Debian packages; never a downloaded browser).
if ! command -v chromium >/dev/null 2>&1; then
  if [ "$(id -u)" = "0" ]; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver >/dev/null
  else
    echo "error: the browser tests need Debian's chromium: sudo apt-get install chromium chromium-driver" >&2
    exit 2
  fi
fi

# A C/C++ toolchain and CMake build the imarker_msgs ROS interface package (ros/imarker_msgs).
if ! command -v cmake >/dev/null 2>&1 || ! command -v c++ >/dev/null 2>&1 || ! command -v make >/dev/null 2>&1; then
  if [ "$(id -u)" = "0" ]; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq cmake g++ make >/dev/null
  else
    echo "error: building imarker_msgs needs cmake, g++ and make: sudo apt-get install cmake g++ make" >&2
    exit 2
  fi
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e '.[dev]'

# The node's typed messages (imarker_msgs) built from ros/imarker_msgs with the rosidl wheels
# (skipped when the installed build matches the interface files).
bash scripts/build_imarker_msgs.sh .venv

# The lint gate first (pyproject.toml [tool.ruff]: pyflakes, pycodestyle, complexity limits).
.venv/bin/python -m ruff check .

# The numba kernels compiled (or loaded) once before the test workers start: two workers compiling
# the same kernels into one cache at once can leave a file another process then loads half-written
# (numba's cache is not safe for concurrent writers, numba/numba#4807).
.venv/bin/python -c "from imarker.warmup import prepare; prepare(announce=print)"

# ROS 2 traffic never leaves this machine; each ROS test picks its own ROS_DOMAIN_ID.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export MPLBACKEND=Agg
exec .venv/bin/python -m pytest -n 2 "$@"
