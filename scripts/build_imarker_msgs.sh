#!/usr/bin/env bash
# Build and install the imarker_msgs ROS 2 interface package (ros/imarker_msgs) into a Python
# venv that has the ROS 2 pip wheels (pip install 'imarker[ros,ros-build]'); no ROS install needed.
# Usage: bash scripts/build_imarker_msgs.sh [VENV]   (default: .venv, or the active $VIRTUAL_ENV)
# With a sourced ROS 2 install, build it with colcon instead: colcon build --base-paths ros
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=$(cd "${1:-${VIRTUAL_ENV:-.venv}}" && pwd)
PY="$VENV/bin/python"
for tool in cmake make c++; do
  command -v "$tool" >/dev/null 2>&1 || { echo "error: building imarker_msgs needs $tool (apt-get install cmake g++ make)" >&2; exit 2; }
done
"$PY" -c "import rosidl_generator_py, ament_package" 2>/dev/null || {
  echo "error: $VENV lacks the ROS build wheels; run: $PY -m pip install 'imarker[ros-build]'" >&2; exit 2; }
SOURCE_HASH=$(cd ros/imarker_msgs && find . -type f | LC_ALL=C sort | xargs sha256sum | sha256sum | cut -d' ' -f1)
STAMP="$VENV/share/imarker_msgs/imarker_source.sha256"
if [ -z "${FORCE:-}" ] && [ "$(cat "$STAMP" 2>/dev/null)" = "$SOURCE_HASH" ] \
   && "$PY" -c "import imarker_msgs.msg" 2>/dev/null; then
  echo "imarker_msgs in $VENV is up to date (FORCE=1 rebuilds)"
  exit 0
fi
BUILD=${IMARKER_MSGS_BUILD_DIR:-build/imarker_msgs}
mkdir -p "$(dirname "$BUILD")"
# The ROS wheels' libraries live in $VENV/lib (the wheels' bootstrapper adds it at run time).
export LD_LIBRARY_PATH="$VENV/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export PATH="$VENV/bin:$PATH"
cmake -S ros/imarker_msgs -B "$BUILD" -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_PREFIX_PATH="$VENV" -DCMAKE_INSTALL_PREFIX="$VENV" \
  -DPython3_EXECUTABLE="$PY" -DPython3_FIND_VIRTUALENV=ONLY -DBUILD_TESTING=OFF >"$BUILD.log" 2>&1 \
  || { tail -30 "$BUILD.log" >&2; echo "error: cmake configure of imarker_msgs failed (full log: $BUILD.log)" >&2; exit 1; }
cmake --build "$BUILD" -j "${CMAKE_BUILD_PARALLEL_LEVEL:-2}" >>"$BUILD.log" 2>&1 \
  || { tail -30 "$BUILD.log" >&2; echo "error: building imarker_msgs failed (full log: $BUILD.log)" >&2; exit 1; }
cmake --install "$BUILD" >>"$BUILD.log" 2>&1 \
  || { tail -30 "$BUILD.log" >&2; echo "error: installing imarker_msgs failed (full log: $BUILD.log)" >&2; exit 1; }
"$PY" -c "from imarker_msgs.msg import MarkerDetectionArray; from imarker_msgs.srv import DetectMarkers; MarkerDetectionArray()" \
  || { echo "error: imarker_msgs was installed into $VENV but does not import" >&2; exit 1; }
echo "$SOURCE_HASH" >"$STAMP"
echo "imarker_msgs installed into $VENV"
