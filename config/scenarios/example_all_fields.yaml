# Every documented scenario field, for operators building their own (not part of the paper).
#   alpha_1..alpha_4     motor efficiency (eq. 9), 1 = healthy, (0, 1]
#   payload_mass         kg on the platform (shared by both bars)
#   force_x/y/z, torque_z  external wrench on the platform, N and N·m (J^T F_ext in eq. 9)
#   mass_scale           modelling error: true link masses / the nominal model's
#   friction_scale       modelling error: true friction / nominal
#   sensor_noise_std     rad, white noise on the reported joint positions
#   encoder_dropout      probability per sample that a joint repeats its previous reading
#   command_delay_steps  extra control periods between command and torque
fault_injector:
  ros__parameters:
    scenario:
      name: example_all_fields
      description: "modelling error, sensor noise, dropout, delay, payload change and a push"
      initial: {mass_scale: 1.2, friction_scale: 1.5, sensor_noise_std: 1.0e-5}
      events:
        time: [5.0, 8.0, 12.0, 12.5, 20.0]
        field: [payload_mass, encoder_dropout, force_z, force_z, command_delay_steps]
        value: [1.0, 0.01, -20.0, 0.0, 1]
