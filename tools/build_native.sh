#!/usr/bin/env bash
# Build par4's compiled hot paths (native/CMakeLists.txt) for the venv's Python and put each module
# next to the Python it stands in for:
#   par4_sim._plant_core       (native/plant_core: the simulator's integrator in C++) against the
#                              venv's pin wheel - its Pinocchio library, CMake package, Boost
#                              headers - and the cmeel-eigen headers (requirements.txt);
#   par4_control._control_core (native/control_core: the controller's tick in C).
#
# Usage: tools/build_native.sh VENV_DIR
#
# Idempotent: returns at once while VENV/.native.stamp is newer than the sources and this script
# and the modules are there. The modules are optional at run time (par4_sim.model and
# par4_control.controllers fall back to their pure-Python references, saying so), but a failed
# build here is an error: make setup builds them.
set -euo pipefail

say() { printf 'build_native: %s\n' "$*"; }
die() { printf 'build_native: error: %s\n' "$*" >&2; exit 1; }

[ $# -eq 1 ] || { echo "usage: $0 VENV_DIR" >&2; exit 2; }
[ -x "$1/bin/python" ] || die "$1/bin/python not found: not a venv"
VENV=$(cd "$1" && pwd)
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
SRC="$REPO/native"
BUILD="$REPO/build/native"
STAMP="$VENV/.native.stamp"
PY="$VENV/bin/python"

# The module's file suffix and the wheels' prefix (site-packages/cmeel.prefix).
{ read -r SUFFIX; read -r PREFIX; } < <("$PY" -c 'import os, sysconfig
print(sysconfig.get_config_var("EXT_SUFFIX"))
print(os.path.join(sysconfig.get_paths()["purelib"], "cmeel.prefix"))')
MODULES=("par4_sim/_plant_core" "par4_control/_control_core")
[ -d "$PREFIX/lib/cmake/pinocchio" ] || die "no Pinocchio CMake package under $PREFIX (is pin installed?)"

present=1
for m in "${MODULES[@]}"; do [ -f "$REPO/$m$SUFFIX" ] || present=0; done
if [ -f "$STAMP" ] && [ "$present" = 1 ] \
   && [ -z "$(find "$SRC" "$0" "$VENV/.deps.stamp" -newer "$STAMP" -print -quit 2>/dev/null)" ]; then
  touch "$STAMP"
  say "compiled modules are up to date"
  exit 0
fi

start=$SECONDS
command -v cmake >/dev/null || die "cmake not found (apt-get install cmake)"
command -v c++ >/dev/null && command -v cc >/dev/null || die "C and C++ compilers are needed (apt-get install g++)"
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
say "building (the integrator is one translation unit, about a minute)"
cmake --build "$BUILD" >"$BUILD/build.log" 2>&1 \
  || { tail -n 40 "$BUILD/build.log" >&2; die "build failed (log: $BUILD/build.log)"; }
for m in "${MODULES[@]}"; do
  built=$(find "$BUILD" -name "$(basename "$m")$SUFFIX" -print -quit)
  [ -n "$built" ] || die "the build made no $(basename "$m")$SUFFIX"
  cp -f "$built" "$REPO/$m$SUFFIX.tmp"
  mv -f "$REPO/$m$SUFFIX.tmp" "$REPO/$m$SUFFIX"
  ( cd / && "$PY" -c "import sys; sys.path.insert(0, sys.argv[1]); import ${m//\//.}" "$REPO" ) \
    || die "$m$SUFFIX was built but does not import"
done
touch "$STAMP"
say "built ${MODULES[*]/%/$SUFFIX} in $((SECONDS - start)) s"
