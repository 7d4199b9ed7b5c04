# Nominal operation with white noise on the reported joint angles (not part of the paper): what an
# identification from bags must cope with. 1e-4 rad is ~50 encoder counts at the joint (2 pi / (131072 x 25)
# = 1.9e-6 rad per count), 0.3 N·m of SPD-TDE torque jitter at kp* m_bar; the controller sees it too.
fault_injector:
  ros__parameters:
    scenario:
      name: sensor_noise
      description: "nominal, 1e-4 rad white noise on the measured joint angles"
      initial: {sensor_noise_std: 1.0e-4}
