# par4_control._control_core: the controller's tick in C (no dependency beyond CPython).
Python3_add_library(_control_core MODULE WITH_SOABI control_core.c)
set_target_properties(_control_core PROPERTIES C_STANDARD 11 C_STANDARD_REQUIRED ON)
# Bit-identical to the Python reference: plain IEEE arithmetic in source order (no FMA contraction,
# no fast-math).
target_compile_options(_control_core PRIVATE -O2 -ffp-contract=off -fno-fast-math -Wall -Wextra)
