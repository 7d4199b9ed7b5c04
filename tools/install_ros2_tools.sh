#!/usr/bin/env bash
# Install the real ROS 2 Jazzy launch system and command-line tools (launch, launch_ros,
# `ros2 launch/run/param/topic/...`) into the venv from their source archives, for machines with
# no ROS install (no PyPI wheels exist for them): pure-Python packages with
# `pip install --no-deps --no-build-isolation`, and composition_interfaces (a rosidl package that
# launch_ros imports) built with CMake like par4_msgs. Their PyPI dependencies (osrf-pycommon,
# argcomplete, psutil) are pinned in requirements.txt.
#
# Usage: tools/install_ros2_tools.sh VENV_DIR [SOURCES_DIR]
#   SOURCES_DIR (default $PAR4_ROS2_SOURCES or /work/shared/ros2-sources) holds the *-jazzy.tar.gz
#   archives (see its README). Where they are absent this says so and exits 0: the tests that need
#   the tools skip with that reason.
#
# Idempotent: returns at once while VENV/.ros2_tools.stamp is newer than the archives and this script.
set -euo pipefail

say() { printf 'install_ros2_tools: %s\n' "$*"; }
die() { printf 'install_ros2_tools: error: %s\n' "$*" >&2; exit 1; }

[ $# -ge 1 ] && [ $# -le 2 ] || { echo "usage: $0 VENV_DIR [SOURCES_DIR]" >&2; exit 2; }
[ -x "$1/bin/python" ] || die "$1/bin/python not found: not a venv"
VENV=$(cd "$1" && pwd)
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
SELF="$REPO/tools/install_ros2_tools.sh"
SOURCES="${2:-${PAR4_ROS2_SOURCES:-/work/shared/ros2-sources}}"
STAMP="$VENV/.ros2_tools.stamp"
PY="$VENV/bin/python"

ARCHIVES=(launch launch_ros ros2cli rosidl_runtime_py rcl_interfaces)
for a in "${ARCHIVES[@]}"; do
  if [ ! -f "$SOURCES/$a-jazzy.tar.gz" ]; then
    say "no $SOURCES/$a-jazzy.tar.gz: not installing launch/ros2cli (their tests will skip)"
    exit 0
  fi
done

# Package directories inside the unpacked archives, in dependency order.
PACKAGES=(rosidl_runtime_py
          launch/launch launch/launch_xml launch/launch_yaml
          ros2cli/ros2cli ros2cli/ros2pkg ros2cli/ros2run ros2cli/ros2node ros2cli/ros2service
          ros2cli/ros2param ros2cli/ros2topic ros2cli/ros2interface
          launch_ros/launch_ros launch_ros/ros2launch)

if [ -f "$STAMP" ] && [ -z "$(find "${ARCHIVES[@]/#/$SOURCES/}" "$SELF" -newer "$STAMP" -print -quit 2>/dev/null)" ] \
   && "$PY" -c 'import launch_ros, ros2cli, composition_interfaces.srv' 2>/dev/null; then
  say "launch, launch_ros and ros2cli are up to date in $VENV"
  exit 0
fi

start=$SECONDS
WORK="$REPO/build/ros2-sources"
rm -rf "$WORK"
mkdir -p "$WORK"
for a in "${ARCHIVES[@]}"; do tar -xzf "$SOURCES/$a-jazzy.tar.gz" -C "$WORK"; done  # each unpacks to $a/

# composition_interfaces: a rosidl package, built against the venv's rosidl like par4_msgs.
bash "$REPO/tools/build_interfaces.sh" "$VENV" "$WORK/rcl_interfaces/composition_interfaces"

dirs=()
for p in "${PACKAGES[@]}"; do
  [ -f "$WORK/$p/setup.py" ] || die "$WORK/$p/setup.py missing: unexpected archive layout"
  dirs+=("$WORK/$p")
done
say "installing ${#PACKAGES[@]} packages into $VENV"
"$PY" -m pip install -q --no-deps --no-build-isolation "${dirs[@]}" 2>&1 \
  | { grep -v "^WARNING: Location 'file:" || true; }

( cd / && "$PY" -c 'import launch, launch_ros, ros2launch, ros2cli, ros2param, composition_interfaces.srv' ) \
  || die "installed, but launch/launch_ros/ros2cli do not import"
touch "$STAMP"
say "launch, launch_ros and ros2cli installed in $((SECONDS - start)) s"
