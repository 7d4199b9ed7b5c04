#!/usr/bin/env bash
# Build par4_sim._plant_core (native/plant_core: the simulator's integrator in C++) against the
# venv's pin wheel - its Pinocchio library, CMake package, Boost headers - and the cmeel-eigen
# headers (requirements.txt), and put the module next to par4_sim/model.py.
#
# Usage: tools/build_plant_core.sh VENV_DIR
#
# Idempotent: returns at once while VENV/.plant_core.stamp is newer than the sources and this
# script and the module is there. The module is optional at run time (par4_sim.model falls back to
# the pure-Python integrator, saying so), but a failed build here is an error: make setup builds it.
set -euo pipefail

say() { printf 'build_plant_core: %s\n' "$*"; }
die() { printf 'build_plant_core: error: %s\n' "$*" >&2; exit 1; }

[ $# -eq 1 ] || { echo "usage: $0 VENV_DIR" >&2; exit 2; }
[ -x "$1/bin/python" ] || die "$1/bin/python not found: not a venv"
VENV=$(cd "$1" && pwd)
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
SRC="$REPO/native/plant_core"
BUILD="$REPO/build/plant_core"
STAMP="$VENV/.plant_core.stamp"
PY="$VENV/bin/python"

# The module's file suffix and the wheels' prefix (site-packages/cmeel.prefix).
{ read -r SUFFIX; read -r PREFIX; } < <("$PY" -c 'import os, sysconfig
print(sysconfig.get_config_var("EXT_SUFFIX"))
print(os.path.join(sysconfig.get_paths()["purelib"], "cmeel.prefix"))')
TARGET="$REPO/par4_sim/_plant_core$SUFFIX"
[ -d "$PREFIX/lib/cmake/pinocchio" ] || die "no Pinocchio CMake package under $PREFIX (is pin installed?)"

if [ -f "$STAMP" ] && [ -f "$TARGET" ] \
   && [ -z "$(find "$SRC" "$0" "$VENV/.deps.stamp" -newer "$STAMP" -print -quit 2>/dev/null)" ]; then
  touch "$STAMP"
  say "_plant_core is up to date"
  exit 0
fi

start=$SECONDS
command -v cmake >/dev/null || die "cmake not found (apt-get install cmake)"
command -v c++ >/dev/null || die "a C++ compiler is needed (apt-get install g++)"
[ -f "$PREFIX/include/eigen3/Eigen/Core" ] || die "Eigen headers missing under $PREFIX/include/eigen3 (cmeel-eigen, requirements.txt)"

if [ -f "$BUILD/CMakeCache.txt" ] && ! grep -qF "$PREFIX" "$BUILD/CMakeCache.txt"; then
  say "build dir was configured for another venv: wiping $BUILD"
  rm -rf "$BUILD"
fi
mkdir -p "$BUILD"
gen=()
if [ ! -f "$BUILD/CMakeCache.txt" ] && command -v ninja >/dev/null; then gen=(-G Ninja); fi

say "configuring (Pinocchio from $PREFIX)"
cmake -S "$SRC" -B "$BUILD" "${gen[@]}" -DCMAKE_BUILD_TYPE=Release \
  -DCMAKE_PREFIX_PATH="$PREFIX" -DPython3_EXECUTABLE="$PY" -DPython3_FIND_VIRTUALENV=ONLY \
  >"$BUILD/configure.log" 2>&1 || { tail -n 40 "$BUILD/configure.log" >&2; die "cmake configure failed (log: $BUILD/configure.log)"; }
say "building (one translation unit, about a minute)"
cmake --build "$BUILD" >"$BUILD/build.log" 2>&1 \
  || { tail -n 40 "$BUILD/build.log" >&2; die "build failed (log: $BUILD/build.log)"; }
cp -f "$BUILD/_plant_core$SUFFIX" "$TARGET.tmp"
mv -f "$TARGET.tmp" "$TARGET"
( cd / && "$PY" -c "import sys; sys.path.insert(0, sys.argv[1]); import par4_sim._plant_core" "$REPO" ) \
  || die "the module was built but does not import"
touch "$STAMP"
say "built par4_sim/_plant_core$SUFFIX in $((SECONDS - start)) s"
