# par4 parameter schema: one entry per parameter of config/par4.yaml, the single place that says what a
# parameter is. The nodes' ParameterDescriptors (`ros2 param describe`), their on-set validation and the
# README's parameter table are derived from it (par4_control.param_schema); test/test_param_schema.py
# fails when par4.yaml and this file disagree (a key without an entry, an entry without a key, a default
# outside its own spec). Values themselves live only in par4.yaml.
#
# Sections as in par4.yaml (`/**` for what every node shares, then one per node); names dotted as the
# nodes see them. Per entry:
#   type         bool | integer | double | string | double_array | integer_array
#   unit         SI unit ("-" when dimensionless; counts name what they count)
#   description  one line
#   read_only    true: taken once at start, refused afterwards. false (live): honoured at once.
#                A parameter is never live and ignored.
#   range        scalars: the allowed interval; arrays: the interval of every element. Brackets state
#                inclusive "[" "]" or exclusive "(" ")" bounds; bounds are numbers, inf, pi, or the name of
#                a `derived:` quantity. Doubles must always be finite, whatever the range.
#   length       arrays: an exact length, or an interval such as "[8, inf)"; length_multiple_of: rows
#   choices      strings: the accepted values (choices_from: the name of a par4_msgs_py.wiring tuple,
#                for a choice the wiring also encodes, so it is written once)
#
# Adding a parameter = its key in par4.yaml + one entry here.

derived:  # bounds computed from par4.yaml, so no number is written twice
  drive_peak_torque:
    product: [plant/drive.command_full_scale, plant/drive.torque_per_volt]
    unit: N·m
    description: the drives' peak joint torque

/**:
  sample_time: {type: double, unit: s, range: "(0, inf)", read_only: true,
                description: "the control period: the plant steps, the controller ticks and the plan is sampled at it"}
  geometry.l1: {type: double, unit: m, range: "(0, inf)", read_only: true,
                description: "upper (active) arm length |B_i A_i| (paper Table 1)"}
  geometry.l2: {type: double, unit: m, range: "(0, inf)", read_only: true,
                description: "lower (passive) arm length |A_i D_i| (paper Table 1)"}
  geometry.r: {type: double, unit: m, range: "(0, inf)", read_only: true,
               description: "base radius |O B_i| (paper Table 1)"}
  geometry.d: {type: double, unit: m, range: "(0, inf)", read_only: true,
               description: "moving platform length along x (paper Table 1)"}
  geometry.h: {type: double, unit: m, range: "(0, inf)", read_only: true,
               description: "parallelogram bar length (paper Table 1)"}
  geometry.d_i: {type: double_array, unit: m, length: 4, read_only: true,
                 description: "offset C_i -> D_i along x, per arm (paper Table 1)"}
  geometry.h_i: {type: double_array, unit: m, length: 4, read_only: true,
                 description: "offset C_i -> D_i along y, per arm (paper Table 1)"}
  limits.q_min: {type: double_array, unit: rad, length: 4, range: "[-pi, pi]", read_only: true,
                 description: "lower joint limit per arm; each below its q_max"}
  limits.q_max: {type: double_array, unit: rad, length: 4, range: "[-pi, pi]", read_only: true,
                 description: "upper joint limit per arm"}
  limits.theta_min: {type: double, unit: rad, range: "[-pi, pi]", read_only: true,
                     description: "lower limit of the platform rotation theta"}
  limits.theta_max: {type: double, unit: rad, range: "[-pi, pi]", read_only: true,
                     description: "upper limit of the platform rotation theta"}
  limits.cond_max: {type: double, unit: "-", range: "[1, inf)", read_only: true,
                    description: "largest accepted condition number of J = -A^-1 B (eq. 7); cond(J) >= 1"}
  model.rotor_inertia: {type: double, unit: kg·m², range: "[0, inf)", read_only: true,
                        description: "servo rotor inertia, motor side (reflected x gear_ratio²)"}
  model.gear_ratio: {type: double, unit: "-", range: "(0, inf)", read_only: true,
                     description: "reducer ratio, motor turns per joint turn"}
  model.upper_arm_mass: {type: double, unit: kg, range: "[0, inf)", read_only: true,
                         description: "mass of one upper (active) arm"}
  model.upper_arm_com: {type: double, unit: m, range: "[0, inf)", read_only: true,
                        description: "upper arm centre of mass, distance from B_i along the arm"}
  model.upper_arm_inertia: {type: double, unit: kg·m², range: "[0, inf)", read_only: true,
                            description: "upper arm inertia about its centre of mass, axis of rotation"}
  model.lower_arm_mass: {type: double, unit: kg, range: "[0, inf)", read_only: true,
                         description: "mass of one lower (passive) arm, a uniform rod"}
  model.platform_base_mass: {type: double, unit: kg, range: "(0, inf)", read_only: true,
                             description: "lower bar of the platform (arms 3, 4); > 0 or M(q) is singular"}
  model.platform_top_mass: {type: double, unit: kg, range: "(0, inf)", read_only: true,
                            description: "upper bar of the platform (arms 1, 2); > 0 or M(q) is singular"}
  model.platform_bar_mass: {type: double, unit: kg, range: "[0, inf)", read_only: true,
                            description: "each parallelogram bar pair, lumped as one rod of length h"}
  model.payload_mass: {type: double, unit: kg, range: "[0, inf)", read_only: true,
                       description: "fixed payload on both bars; the fault state's payload adds to it"}
  model.gravity: {type: double, unit: m/s², range: "[0, inf)", read_only: true,
                  description: "gravitational acceleration along -z"}
  model.viscous_friction: {type: double_array, unit: N·m·s/rad, length: 4, range: "[0, inf)", read_only: true,
                           description: "viscous joint friction B per joint (gear + motor + amplifier)"}
  model.coulomb_friction: {type: double_array, unit: N·m, length: 4, range: "[0, inf)", read_only: true,
                           description: "Coulomb joint friction per joint"}
  model.coulomb_velocity: {type: double, unit: rad/s, range: "(0, inf)", read_only: true,
                           description: "width of the tanh smoothing of Coulomb friction"}
  model.end_stop_min: {type: double_array, unit: rad, length: 4, range: "[-pi, 0)", read_only: true,
                       description: "mechanical end stop of each shoulder, lower side (beyond the soft limits)"}
  model.end_stop_max: {type: double_array, unit: rad, length: 4, range: "(0, pi]", read_only: true,
                       description: "mechanical end stop of each shoulder, upper side (beyond the soft limits)"}
  model.end_stop_stiffness: {type: double, unit: N·m/rad, range: "[0, inf)", read_only: true,
                             description: "contact stiffness of the shoulder end stops (0 with damping 0 = no stops)"}
  model.end_stop_damping: {type: double, unit: N·m·s/rad, range: "[0, inf)", read_only: true,
                           description: "contact damping of the shoulder end stops (pushes out only)"}
  model.theta_stop_min: {type: double, unit: rad, range: "[-pi, 0)", read_only: true,
                         description: "end stop of the platform rotation theta, lower side (the singularity is at -pi/2)"}
  model.theta_stop_max: {type: double, unit: rad, range: "(0, pi]", read_only: true,
                         description: "end stop of the platform rotation theta, upper side (the singularity is at pi/2)"}
  model.theta_stop_stiffness: {type: double, unit: N·m/rad, range: "[0, inf)", read_only: true,
                               description: "contact stiffness of the theta end stops"}
  model.theta_stop_damping: {type: double, unit: N·m·s/rad, range: "[0, inf)", read_only: true,
                             description: "contact damping of the theta end stops"}
  model.end_stop_substeps: {type: integer, unit: steps, range: "[1, 100]", read_only: true,
                            description: "a sub-step on or reaching a stop runs as this many shorter ones (stiff contact)"}

ik_service:
  # ik_node reads max_poses on every request, so a change holds from the next request on.
  max_poses: {type: integer, unit: poses, range: "[1, 1000000]", read_only: false,
              description: "largest accepted request; larger ones are refused (memory and latency guard)"}

trajectory_generator:
  # The plan is made once, when the platform pose is first known: every parameter is read-only.
  path: {type: string, unit: "-", choices: [circle, point_to_point, waypoints], read_only: true,
         description: "which path to plan (taken once at start)"}
  circle.center: {type: double_array, unit: m, length: 3, read_only: true,
                  description: "circle centre x, y, z (paper eq. 38)"}
  circle.radius: {type: double, unit: m, range: "(0, inf)", read_only: true,
                  description: "circle radius (paper eq. 38)"}
  circle.omega: {type: double, unit: rad/s, read_only: true,
                 description: "angular rate along the circle (paper eq. 38)"}
  circle.theta: {type: double, unit: rad, read_only: true,
                 description: "platform rotation held along the circle"}
  circle.duration: {type: double, unit: s, range: "(0, inf)", read_only: true,
                    description: "time on the circle"}
  point_to_point.goal: {type: double_array, unit: "m, m, m, rad", length: 4, read_only: true,
                        description: "goal pose x, y, z, theta of a quintic point-to-point move"}
  point_to_point.duration: {type: double, unit: s, range: "(0, inf)", read_only: true,
                            description: "duration of the point-to-point move"}
  waypoints.poses: {type: double_array, unit: "m, m, m, rad", length: "[8, inf)", length_multiple_of: 4,
                    read_only: true, description: "two or more flattened [x, y, z, theta] rows; quintic timing between them"}
  waypoints.segment_duration: {type: double, unit: s, range: "(0, inf)", read_only: true,
                               description: "duration of each segment between waypoints"}
  approach_speed: {type: double, unit: m/s, range: "(0, inf)", read_only: true,
                   description: "speed of the approach from the current pose to the path start"}
  start_delay: {type: double, unit: s, range: "[0, inf)", read_only: true,
                description: "time between planning and the plan's first sample (the lead-in's start)"}
  spin_up: {type: double, unit: s, range: "[0, 10]", read_only: true,
            description: "lead-in along the path from rest into its start (the path's own rate ramped 0 -> 1); 0 = none"}
  max_joint_velocity: {type: double, unit: rad/s, range: "(0, inf)", read_only: true,
                       description: "drive limit: a path needing faster joints is refused"}
  max_joint_acceleration: {type: double, unit: rad/s², range: "(0, inf)", read_only: true,
                           description: "drive limit: a path needing larger joint accelerations is refused"}
  wait_for_subscribers: {type: integer, unit: subscribers, range: "[0, 16]", read_only: true,
                         description: "readers of the reference (controller, fault injector [+ recorder]) matched before the plan is published and its start fixed, and that have it before the node exits; the task reference waits for this minus 2 (the recorder)"}

controller:
  # Live parameters are validated as a set (par4_control.gain_check) on top of these per-value specs.
  controller_type: {type: string, unit: "-", choices_from: CONTROLLER_TYPES, read_only: false,
                    description: "control law: PD, synchronous PD (eq. 17) or SPD with time-delay estimation (eq. 23)"}
  kp: {type: double_array, unit: N·m/rad, length: 4, range: "(0, inf)", read_only: false,
       description: "PD/SPD proportional gain per joint (paper Table 2 in volts x drive.torque_per_volt)"}
  kd: {type: double_array, unit: N·m·s/rad, length: 4, range: "(0, inf)", read_only: false,
       description: "PD/SPD derivative gain per joint (paper Table 2 in volts x drive.torque_per_volt)"}
  beta: {type: double_array, unit: "-", length: 4, range: "[0, inf)", read_only: false,
         description: "SPD and SPD-TDE cross-coupling of adjacent joints (eq. 14)"}
  kp_star: {type: double_array, unit: s⁻², length: 4, range: "(0, inf)", read_only: false,
            description: "SPD-TDE proportional gain per joint (eq. 23)"}
  kd_star: {type: double_array, unit: s⁻¹, length: 4, range: "(0, inf)", read_only: false,
            description: "SPD-TDE derivative gain per joint (eq. 23)"}
  m_bar: {type: double_array, unit: kg·m², length: 4, range: "(0, inf)", read_only: false,
          description: "SPD-TDE constant inertia estimate per joint; 0 < m_bar < 2 M(q) (eq. 25)"}
  # Upper bound: the gain check's cost grows about as L³ (eigenvalues of a closed loop of size
  # 4(2L + 3) at 18 workspace poses). Measured (median, 2 shared cores; bench/bench_gain_check.py):
  # L = 1: 4-6 ms, 5: 10-14 ms, 10: 45-58 ms, 20: 220-290 ms, 60: 3.7-4.5 s. L <= 10 keeps one check
  # near 50 ms.
  delay_steps: {type: integer, unit: periods, range: "[1, 10]", read_only: false,
                description: "TDE delay L in control periods (paper: L = T, one period)"}
  accel_filter_hz: {type: double, unit: Hz, range: "[0, inf)", read_only: false,
                    description: "first-order low-pass on the measured joint acceleration for the TDE; 0 = off (paper)"}
  torque_limit: {type: double_array, unit: N·m, length: 4, range: "(0, drive_peak_torque]", read_only: false,
                 description: "saturation of each joint command; at most {drive_peak_torque}"}
  state_timeout: {type: double, unit: s, range: "[0, inf)", read_only: false,
                  description: "a joint state older than this at a tick gives zero torque"}
  reference_timeout: {type: double, unit: s, range: "[0, inf)", read_only: false,
                      description: "time after the plan's end until the reference counts as stale; 0 = hold the end"}
  blend_time: {type: double, unit: s, range: "[0, inf)", read_only: false,
               description: "a gain or law change blends from the old output over this time (bumpless)"}
  wait_for_subscribers: {type: integer, unit: subscribers, range: "[0, 16]", read_only: true,
                         description: "lockstep: command subscribers (plant, recorder) before the first command"}
  auto_enable: {type: bool, unit: "-", read_only: false,
                description: "ask the drive bridge for its first enable (/par4/start) once, when first active with a plan; never past an e-stop or trip"}
  reentry_time: {type: double, unit: s, range: "[0, inf)", read_only: false,
                 description: "after the drives were off, the path resumes from rest, its time ramping up to full speed over this"}
  realtime_priority: {type: integer, unit: "-", range: "[0, 99]", read_only: true,
                      description: "real time: SCHED_FIFO priority of the loop's threads (0 = off; falls back to nice -10)"}
  realtime_cpu: {type: integer, unit: "-", range: "[-1, 1023]", read_only: true,
                 description: "real time: pin the node's threads to this CPU (-1 = any; refused -> any, reported)"}
  compute_backend: {type: string, unit: "-", choices: [auto, python, compiled], read_only: true,
                    description: "the tick's law, reference sampling and state reading: python (reference), compiled (par4_control._control_core, same bits), auto = compiled if built"}
  gain_check.grid_x: {type: double_array, unit: m, length: "[1, inf)", read_only: true,
                      description: "x of the poses (a grid, theta = 0) where the gain check evaluates M(q)"}
  gain_check.grid_y: {type: double_array, unit: m, length: "[1, inf)", read_only: true,
                      description: "y of the gain check's grid of poses"}
  gain_check.grid_z: {type: double_array, unit: m, length: "[1, inf)", read_only: true,
                      description: "z of the gain check's grid of poses"}

fault_injector:
  # The scenario is loaded once at start: every parameter is read-only.
  scenario: {type: string, unit: "-", read_only: true,
             description: "path to a scenario YAML (config/scenarios/*.yaml), taken once at start; empty = nominal"}
  publish_period: {type: double, unit: s, range: "(0, inf)", read_only: true,
                   description: "period of the re-publication of the fault state in force"}
  wait_for_subscribers: {type: integer, unit: subscribers, range: "[0, 16]", read_only: true,
                         description: "readers of the schedule (plant [+ recorder]) that have it before the node exits"}

plant:
  clock_mode: {type: string, unit: "-", choices: [lockstep, realtime], read_only: true,
               description: "lockstep: the plant owns /clock and steps on each command; realtime: wall-clock loop"}
  backend: {type: string, unit: "-", choices: [sim, can], read_only: true,
            description: "what the bridge drives: the simulator, or the cell's boards over CAN (can.*)"}
  internal_steps: {type: integer, unit: steps, range: "[1, 100]", read_only: true,
                   description: "integration sub-steps per control period"}
  dynamics_backend: {type: string, unit: "-", choices: [auto, python, compiled], read_only: true,
                     description: "simulator integrator: python (reference), compiled (par4_sim._plant_core, same bits), auto = compiled if built"}
  initial_pose: {type: double_array, unit: "m, m, m, rad", length: 4, read_only: true,
                 description: "start pose x, y, z, theta, at rest (checked by IK at start)"}
  watchdog_periods: {type: integer, unit: periods, range: "[1, 20]", read_only: false,
                     description: "control periods without a valid command before torque off and brakes (latched until /par4/enable)"}
  wait_for_subscribers: {type: integer_array, unit: subscribers, length: 2, range: "[0, 16]", read_only: true,
                         description: "tick 0 (both modes) waits for this many joint_states, platform_pose subscribers"}
  realtime_priority: {type: integer, unit: "-", range: "[0, 99]", read_only: true,
                      description: "real time: SCHED_FIFO priority of every thread (0 = off; falls back to nice -10)"}
  realtime_cpu: {type: integer, unit: "-", range: "[-1, 1023]", read_only: true,
                 description: "real time: pin the node's threads to this CPU (-1 = any; refused -> any, reported)"}
  wait_for_faults: {type: bool, unit: "-", read_only: true,
                    description: "lockstep: tick 0 waits for the fault injector's first state"}
  drive.torque_per_volt: {type: double, unit: N·m/V, range: "(0, inf)", read_only: true,
                          description: "joint torque per volt of analog command"}
  drive.command_full_scale: {type: double, unit: V, range: "(0, inf)", read_only: true,
                             description: "analog command full scale (+-)"}
  drive.command_bits: {type: integer, unit: bits, range: "[1, 32]", read_only: true,
                       description: "DAC resolution over +- full scale"}
  drive.encoder_counts: {type: integer, unit: counts/rev, range: "[1, inf)", read_only: true,
                         description: "encoder counts per motor revolution (x gear_ratio at the joint)"}
  drive.transport_delay_steps: {type: integer, unit: periods, range: "[0, 100]", read_only: true,
                                description: "periods between a command and its torque"}
  drive.start_held: {type: bool, unit: "-", read_only: true,
                     description: "the run starts held at rest by the servos: the first state's effort is their holding torque (lockstep; real time starts on the brakes)"}
  drive.command_timeout_periods: {type: integer, unit: periods, range: "[1, 100]", read_only: true,
                                  description: "the drives' own timeout: a latched command drives at most this many periods without a fresh one (above watchdog_periods)"}
  can.interface: {type: string, unit: "-", choices: [socketcan, udp_multicast, virtual, slcan, pcan, kvaser], read_only: true,
                  description: "python-can interface of the cell's bus (socketcan on the cell; udp_multicast, host only, for the emulated cell)"}
  can.channel: {type: string, unit: "-", read_only: true,
                description: "bus channel: socketcan link (can0) or udp_multicast GROUP[:PORT]"}
  can.bitrate: {type: integer, unit: bit/s, range: "[10000, 1000000]", read_only: true,
                description: "CAN bit rate (socketcan: the link's own; the bus-load figures use it)"}
  can.dbc: {type: string, unit: "-", read_only: true,
            description: "the cell's frame layout (DBC); empty = config/par4_cell.dbc"}
  can.response_timeout: {type: double, unit: s, range: "(0, 10]", read_only: true,
                         description: "lockstep: wall time to wait for a board's sample before it counts as lost"}
  can.max_lost_periods: {type: integer, unit: periods, range: "[0, 20]", read_only: true,
                         description: "consecutive periods without a board's sample that are tolerated; one more turns torque off (latched)"}
  can.emulated: {type: bool, unit: "-", read_only: true,
                 description: "the cell is par4's emulator: fault state sent to it (EMU_FAULT), platform pose from it (EMU_POSE) instead of FK"}
