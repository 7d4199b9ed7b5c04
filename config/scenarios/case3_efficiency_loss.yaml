# Case study 3: motors lose efficiency during the run (times from the trajectory start):
# 10 s motor 1 -15 %, 15 s motor 3 -20 %, 20 s motor 2 -25 %, 30 s motor 4 -30 %.
fault_injector:
  ros__parameters:
    scenario:
      name: case3_efficiency_loss
      description: "loss of motor efficiency at 10, 15, 20 and 30 s"
      initial: {}
      events:
        time: [10.0, 15.0, 20.0, 30.0]
        field: [alpha_1, alpha_3, alpha_2, alpha_4]
        value: [0.85, 0.8, 0.75, 0.7]
