# Case study 2: a 2 kg load on the moving platform, alpha = diag(1, 1, 1, 1).
fault_injector:
  ros__parameters:
    scenario:
      name: case2_payload
      description: "2 kg payload on the platform"
      initial: {payload_mass: 2.0}
