#!/usr/bin/env bash
# Build a rosidl interface package (default: par4_msgs, interfaces/par4_msgs) with plain CMake
# and install it INTO the venv prefix, next to the ROS 2 Jazzy wheels, so that
#     VENV/bin/python -c "from par4_msgs.srv import SolveIK"
# works with no extra environment at run time. tools/install_ros2_tools.sh builds
# composition_interfaces (which launch_ros imports) the same way.
#
# Usage: tools/build_interfaces.sh VENV_DIR [PACKAGE_SOURCE_DIR]
#
# Idempotent: a second call returns at once while VENV/.<package>.stamp is newer than every
# file in the package's source and this script (and the installed package is still there).
# Needs cmake >= 3.20, a C/C++ compiler and the headers of the venv's Python.
set -euo pipefail

say() { printf 'build_interfaces: %s\n' "$*"; }
die() { printf 'build_interfaces: error: %s\n' "$*" >&2; exit 1; }

[ $# -ge 1 ] && [ $# -le 2 ] || { echo "usage: $0 VENV_DIR [PACKAGE_SOURCE_DIR]" >&2; exit 2; }
[ -x "$1/bin/python" ] || die "$1/bin/python not found: not a venv"

VENV=$(cd "$1" && pwd)
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
SELF="$REPO/tools/build_interfaces.sh"
SRC=$(cd "${2:-$REPO/interfaces/par4_msgs}" && pwd)
PKG=$(basename "$SRC")
BUILD="$REPO/build/$PKG"
STAMP="$VENV/.$PKG.stamp"
PY="$VENV/bin/python"

# The venv's site-packages (relative to the prefix) and its Python and NumPy header directories.
{ read -r PYINSTALL; read -r PYINC; read -r NPINC; } < <("$PY" -c 'import os, sys, sysconfig
base = sys.argv[1]
print(os.path.relpath(sysconfig.get_path("purelib", vars={"base": base}), base))
print(sysconfig.get_paths()["include"])
try:
    import numpy
    print(numpy.get_include())
except ImportError:
    print("")' "$VENV")
[ -n "${PYINSTALL:-}" ] && [ -n "${PYINC:-}" ] || die "could not query $PY"
[ -n "${NPINC:-}" ] || die "NumPy is not installed in $VENV"
INDEX_ENTRY="$VENV/share/ament_index/resource_index/packages/$PKG"
MODULE_DIR="$VENV/$PYINSTALL/$PKG"

# --- Rewrite the wheels' exported CMake configs ------------------------------------------------
# The *__rosidl_generator_pyExport.cmake files of the wheels name the Python and NumPy include
# directories of the machine the wheels were built on (/opt/python/cp311-cp311/...). CMake refuses
# an imported target whose include directory does not exist, so point them at this venv's.
# Only files whose line differs are touched: a second run changes nothing. Done on every call
# (a few ms), since reinstalling a wheel brings its foreign paths back.
want="  INTERFACE_INCLUDE_DIRECTORIES \"$PYINC;$NPINC\""
pattern='^  INTERFACE_INCLUDE_DIRECTORIES "[^";]*/include/python3\.[0-9]+;[^";]*/numpy/_core/include"$'
mapfile -t stale < <(grep -lE "$pattern" "$VENV"/share/*/cmake/*.cmake 2>/dev/null \
                     | while read -r f; do grep -qxF "$want" "$f" || printf '%s\n' "$f"; done)
if [ ${#stale[@]} -gt 0 ]; then
  esc=$(printf '%s' "$want" | sed -e 's/[\\&|]/\\&/g')
  sed -i -E "s|$pattern|$esc|" "${stale[@]}"
  say "rewrote the Python/NumPy include paths in ${#stale[@]} exported CMake file(s)"
fi

# --- Fast path -------------------------------------------------------------------------------
if [ -f "$STAMP" ] && [ -f "$INDEX_ENTRY" ] && [ -f "$MODULE_DIR/srv/__init__.py" ] \
   && [ -z "$(find "$SRC" "$SELF" -newer "$STAMP" -print -quit)" ]; then
  touch "$STAMP"  # so that make, which also compares it with the venv's own stamp, sees it fresh
  say "$PKG is up to date in $VENV"
  exit 0
fi

start=$SECONDS
command -v cmake >/dev/null || die "cmake not found (apt-get install cmake)"
command -v c++ >/dev/null || die "a C++ compiler is needed (apt-get install g++)"

# The build environment: the venv's tools and Python first, the venv as the only ROS prefix.
export PATH="$VENV/bin:$PATH"
export AMENT_PREFIX_PATH="$VENV"
export CMAKE_PREFIX_PATH="$VENV"
export LD_LIBRARY_PATH="$VENV/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
unset PYTHONPATH

[ -f "$PYINC/Python.h" ] || die "Python headers missing: $PYINC/Python.h (install the python3.11 dev headers)"
[ -d "$NPINC" ] || die "NumPy headers missing: $NPINC"

# --- Configure, build, install ---------------------------------------------------------------
# A build dir configured for another venv is thrown away (its cache names that venv's Python).
if [ -f "$BUILD/CMakeCache.txt" ] \
   && ! grep -qxF "CMAKE_INSTALL_PREFIX:PATH=$VENV" "$BUILD/CMakeCache.txt"; then
  say "build dir was configured for another prefix: wiping $BUILD"
  rm -rf "$BUILD"
fi
mkdir -p "$BUILD"

gen=()
if [ ! -f "$BUILD/CMakeCache.txt" ] && command -v ninja >/dev/null; then gen=(-G Ninja); fi

say "configuring $PKG (prefix $VENV)"
cmake -S "$SRC" -B "$BUILD" "${gen[@]}" \
  -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_INSTALL_PREFIX="$VENV" \
  -DCMAKE_PREFIX_PATH="$VENV" \
  -DPython3_EXECUTABLE="$PY" \
  -DPython3_FIND_VIRTUALENV=ONLY \
  -DPYTHON_INSTALL_DIR="$PYINSTALL" \
  -DBUILD_TESTING=OFF \
  >"$BUILD/configure.log" 2>&1 || { tail -n 40 "$BUILD/configure.log" >&2; die "cmake configure failed (log: $BUILD/configure.log)"; }

say "building"
cmake --build "$BUILD" --parallel "$(nproc 2>/dev/null || echo 2)" \
  >"$BUILD/build.log" 2>&1 || { tail -n 40 "$BUILD/build.log" >&2; die "build failed (log: $BUILD/build.log)"; }

# Remove what the previous install put in the venv, so that a renamed or deleted interface leaves
# nothing behind.
if [ -f "$BUILD/install_manifest.txt" ]; then
  tr '\n' '\0' <"$BUILD/install_manifest.txt" | xargs -0 rm -f --
fi

say "installing into $VENV"
cmake --install "$BUILD" >"$BUILD/install.log" 2>&1 \
  || { tail -n 40 "$BUILD/install.log" >&2; die "install failed (log: $BUILD/install.log)"; }

# --- Check -----------------------------------------------------------------------------------
[ -f "$INDEX_ENTRY" ] || die "ament index entry missing: $INDEX_ENTRY"
[ -f "$MODULE_DIR/srv/__init__.py" ] || die "generated Python package missing: $MODULE_DIR"
( cd / && env -u AMENT_PREFIX_PATH -u CMAKE_PREFIX_PATH -u LD_LIBRARY_PATH \
    -u _ROS_WHEELS_BOOTSTRAP_COMPLETE \
    "$PY" -c "import importlib, sys; srv = importlib.import_module(sys.argv[1] + '.srv')
[getattr(srv, n).Request() for n in dir(srv) if hasattr(getattr(srv, n), 'Request')]" "$PKG" ) \
  || die "$PKG was installed but does not import"

touch "$STAMP"
say "$PKG built and installed in $((SECONDS - start)) s"
