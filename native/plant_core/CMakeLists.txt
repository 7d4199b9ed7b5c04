# par4_sim._plant_core (native/CMakeLists.txt): against the pin wheel's own Pinocchio, Eigen and
# Boost (the venv's cmeel.prefix); optional at run time (par4_sim.model).
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
# numpy's own random distributions (libnpyrandom.a, shipped in the wheel for extensions): the drive
# model's sensor noise comes from the same numpy Generator in both paths (SimBackend._sense).
execute_process(
  COMMAND ${Python3_EXECUTABLE} -c "import numpy, os; print(os.path.join(os.path.dirname(numpy.__file__), 'random', 'lib'))"
  OUTPUT_VARIABLE NPYRANDOM_DIR OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
find_library(NPYRANDOM npyrandom PATHS ${NPYRANDOM_DIR} NO_DEFAULT_PATH REQUIRED)
find_package(pinocchio REQUIRED)

Python3_add_library(_plant_core MODULE WITH_SOABI plant_core.cpp)
target_include_directories(_plant_core PRIVATE ${Python3_NumPy_INCLUDE_DIRS})
target_link_libraries(_plant_core PRIVATE pinocchio::pinocchio_default ${NPYRANDOM})
# Bit-identical to the Python reference: plain IEEE arithmetic in source order (no contraction into
# FMA, no fast-math) and the libm calls themselves (no sin/cos pair folded into sincos).
target_compile_options(_plant_core PRIVATE -O2 -ffp-contract=off -fno-fast-math
                       -fno-builtin-sin -fno-builtin-cos -fno-builtin-sincos -fno-builtin-tanh
                       -fno-builtin-atan2 -fno-builtin-asin -Wall)
# The venv's libpinocchio_default.so is found through the build RPATH CMake records (the library's
# absolute directory); the module is copied, not installed, next to par4_sim/model.py.
