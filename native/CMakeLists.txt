# par4's compiled hot paths, built by tools/build_native.sh (make setup) into the venv's Python:
#   plant_core   -> par4_sim._plant_core      the simulator's integrator, on the pin wheel's Pinocchio
#   control_core -> par4_control._control_core the controller's tick (plain C)
# Both are optional at run time: each package falls back to its pure-Python reference, saying so.
cmake_minimum_required(VERSION 3.20)
project(par4_native C CXX)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
add_subdirectory(plant_core)
add_subdirectory(control_core)
