# The tuning's own noise case (par4 tune; not part of the paper): nominal with white noise on the
# reported joint angles at half the level of sensor_noise.yaml (5e-5 rad, ~26 encoder counts at the
# joint). Without it the search only sees noise-free encoders and rewards loop gain that passes
# measurement noise on; sensor_noise.yaml (1e-4 rad) stays a scenario the search never sees.
fault_injector:
  ros__parameters:
    scenario:
      name: sensor_noise_tuning
      description: "nominal, 5e-5 rad white noise on the measured joint angles (tuning case)"
      initial: {sensor_noise_std: 5.0e-5}
