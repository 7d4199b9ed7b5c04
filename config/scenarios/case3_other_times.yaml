# Case 3 with other fault times and order (not part of the paper): a scenario `par4 tune` never sees,
# to check that tuned gains are not fitted to case 3's own times. Same losses as case 3, each on
# another motor, at 6, 14, 27 and 35 s from the trajectory start.
fault_injector:
  ros__parameters:
    scenario:
      name: case3_other_times
      description: "loss of motor efficiency at 6, 14, 27 and 35 s (case 3's losses, other times and motors)"
      initial: {}
      events:
        time: [6.0, 14.0, 27.0, 35.0]
        field: [alpha_4, alpha_2, alpha_1, alpha_3]
        value: [0.85, 0.8, 0.75, 0.7]
