# Case study 1 (paper section 4.2): the robot operates normally, alpha = diag(1, 1, 1, 1).
fault_injector:
  ros__parameters:
    scenario:
      name: case1_nominal
      description: "nominal operation, no faults"
      initial: {}
