# par4_sim._plant_core: built by tools/build_plant_core.sh (make setup) against the pin wheel's own
# Pinocchio, Eigen and Boost (the venv's cmeel.prefix); optional at run time (par4_sim.model).
cmake_minimum_required(VERSION 3.20)
project(par4_plant_core CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pinocchio REQUIRED)

Python3_add_library(_plant_core MODULE WITH_SOABI plant_core.cpp)
target_link_libraries(_plant_core PRIVATE pinocchio::pinocchio_default)
# Bit-identical to the Python reference: plain IEEE arithmetic in source order (no contraction into
# FMA, no fast-math) and the libm calls themselves (no sin/cos pair folded into sincos).
target_compile_options(_plant_core PRIVATE -O2 -ffp-contract=off -fno-fast-math
                       -fno-builtin-sin -fno-builtin-cos -fno-builtin-sincos -fno-builtin-tanh
                       -fno-builtin-atan2 -fno-builtin-asin -Wall)
# The venv's libpinocchio_default.so is found through the build RPATH CMake records (the library's
# absolute directory); the module is copied, not installed, next to par4_sim/model.py.
