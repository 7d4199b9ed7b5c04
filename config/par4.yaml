# par4 parameters: one file, standard `node_name: ros__parameters:` form.
# `/**` holds the facts every node shares (geometry, joint limits, the physical model); each node's
# own section holds its settings. SI units throughout: m, rad, kg, kg·m², N·m, s.
# Loaded by the nodes through `--ros-args --params-file config/par4.yaml` and by the offline core
# through par4_control.config (the same file, the same merge rules).
/**:
  ros__parameters:
    sample_time: 0.005          # s, the control period: the plant steps, the controller ticks and the plan is sampled at it
    geometry:                   # paper Table 1, mm -> m
      l1: 0.181                 # upper (active) arm |B_i A_i|
      l2: 0.498                 # lower (passive) arm |A_i D_i|
      r: 0.1365                 # base radius |O B_i|
      d: 0.080                  # moving platform length along x
      h: 0.080                  # parallelogram bar length
      d_i: [0.0207, 0.0207, 0.0207, 0.0207]   # C_i -> D_i along x
      h_i: [0.0207, 0.0207, 0.0207, 0.0207]   # C_i -> D_i along y
    limits:
      q_min: [-0.7854, -0.7854, -0.7854, -0.7854]   # rad, |q| <= pi/4
      q_max: [0.7854, 0.7854, 0.7854, 0.7854]
      theta_min: -0.7854        # rad, platform rotation
      theta_max: 0.7854
      cond_max: 200.0           # largest accepted cond(J) (J = -A^-1 B, eq. 7)
    model:                      # rigid-body model used by the plant and by the controller's gain check
      rotor_inertia: 0.4e-4     # kg·m², 400 W servo rotor (motor side)
      gear_ratio: 25.0          # 1:25 reducer
      # Link masses, joint damping and Coulomb friction: fitted by `par4 calibrate` (2026-12-21) to the
      # paper's PD tracking RMSE only (Tables 3 and 5, per joint, cases 1 and 2; README, Results:
      # Calibration); every other entry of Tables 3-6 is then a prediction. The masses are the material
      # estimates (aluminium arm 0.35 kg, carbon rod 0.12 kg, plastic platform 0.25 + 0.20 + 0.04 kg)
      # x 3.268, the fitted link_mass_factor (range 0.5-4: hubs, clamps, bearings and the eight ball
      # joints are not in the estimates); rotor and payload are not scaled.
      upper_arm_mass: 1.14382   # kg
      upper_arm_com: 0.0905     # m from B_i along the arm (L1/2)
      upper_arm_inertia: 0.00392167  # kg·m² about its CoM, axis of rotation
      lower_arm_mass: 0.392167  # kg; a uniform rod in the plant (split 50/50 to its ends when lumped)
      platform_base_mass: 0.817015  # kg, lower bar (arms 3, 4) of the platform
      platform_top_mass: 0.653612   # kg, upper bar (arms 1, 2), translates with the parallelogram
      platform_bar_mass: 0.130722   # kg, each parallelogram bar pair lumped as one rod of length h
      payload_mass: 0.0         # kg, fixed payload shared by both bars; the fault state's payload adds to it
      gravity: 9.81             # m/s², along -z
      # N·m·s/rad at the joint (gear + motor + amplifier), fitted (range 2-15; 0.0099 at the motor). The
      # fit is bounded by the paper's SPD-TDE gains, which sit on the discrete stability boundary
      # (Kd*·T = 2) and ran on the testbench with 2 kg: gain-check spectral radius <= 0.996 on the circle
      # with the payload (calibration.STABLE_RADIUS, the margin the hand-chosen 3.5 had), 0.9960 here.
      viscous_friction: [6.18016, 6.18016, 6.18016, 6.18016]
      # N·m at the joint, fitted (range 0-2): the PD rows put it at 0, the bound (README: Calibration).
      coulomb_friction: [0.0, 0.0, 0.0, 0.0]
      coulomb_velocity: 0.01    # rad/s, width of the tanh smoothing of Coulomb friction (its slope
                                # c/v_c sets the plant's step limit: h x friction_scale x c/(v_c M) < 2)
      # Mechanical end stops (the plant; par4_sim.model): unilateral spring-dampers acting only beyond these
      # angles. The chain's parallel singularity (|theta| -> pi/2) lies inside any joint box, even
      # |q| <= pi/4, so theta has a stop too. 0.95 rad is 0.165 rad (9.4 deg) past the soft limits; with
      # joints and theta within 0.15 rad past the stops every closed pose has cond(J) < 500 (test_end_stops).
      end_stop_min: [-0.95, -0.95, -0.95, -0.95]   # rad
      end_stop_max: [0.95, 0.95, 0.95, 0.95]
      # N·m/rad: the full 95 N·m plus gravity (< 10 N·m with 2 kg) rest 1 mrad deep; impacts at up to
      # ~45 rad/s go <= 0.035 rad deep. Too stiff for h = 1 ms (omega = sqrt(k / lambda_min(M)), lambda_min
      # >= 0.0315 kg·m²: omega h = 1.8), hence end_stop_substeps below.
      end_stop_stiffness: 100000.0
      end_stop_damping: 30.0    # N·m·s/rad: damping ratio 0.27 on the lightest mode, restitution ~0.4
      theta_stop_min: -0.95     # rad, 0.165 rad past limits.theta_min/theta_max
      theta_stop_max: 0.95
      # theta is light (1.2e-3 kg·m² effective at the stop, the upper bar and bars with the arms free;
      # 7.7e-3 with 2 kg), and the drives can twist it with up to 95 x sum|dq_i/dtheta| = 87 N·m: 6 mrad
      # deep at rest, up to 0.053 rad in the adversarial tests (0.12 without friction; test_end_stops).
      theta_stop_stiffness: 15000.0  # N·m/rad
      theta_stop_damping: 4.0   # N·m·s/rad: damping ratio 0.47 unloaded, 0.19 with 2 kg
      # A sub-step that is on a stop, or would end on one, runs as this many shorter ones (1 ms -> 0.25
      # ms): stiffest mode, joints and theta on their stops at once, omega h = 0.89 (Verlet limit 2), and
      # the stop damping plus the Coulomb slope stay < 1 in h c / M. Away from the stops nothing changes.
      end_stop_substeps: 4

ik_service:
  ros__parameters:
    max_poses: 200000           # larger requests are refused (memory / latency guard)

trajectory_generator:
  ros__parameters:
    path: circle                # circle | point_to_point | waypoints
    circle:                     # paper eq. 38
      center: [0.0, 0.0, -0.5]
      radius: 0.1
      omega: 0.6283185307179586 # rad/s (0.2 pi)
      theta: 0.0
      duration: 40.0
    point_to_point:
      goal: [0.05, 0.05, -0.45, 0.0]
      duration: 2.0
    waypoints:                  # flattened [x, y, z, theta] rows; quintic timing between them
      poses: [0.0, 0.0, -0.5, 0.0, 0.05, 0.0, -0.5, 0.0, 0.05, 0.05, -0.48, 0.1]
      segment_duration: 1.5
    approach_speed: 0.05        # m/s for the approach from the current pose to the path start
    start_delay: 0.0            # s between planning time and the plan's first sample
    # Lead-in along the path from rest into its start (s; 0 = none): eq. 38 moves at 63 mm/s at t = 0,
    # so a start from rest on it is a velocity step. The spin-up runs the circle at a rate ramped 0 -> 1
    # over this time before t = 0, and the measured 40 s are eq. 38's own (README, How a run starts).
    spin_up: 0.5
    max_joint_velocity: 3.0     # rad/s, drive limit: faster paths are refused
    max_joint_acceleration: 60.0  # rad/s²
    wait_for_subscribers: 1     # reference readers matched before the plan goes out (par4 launch: controller, fault injector [+ recorder])

controller:
  ros__parameters:
    controller_type: spd_tde    # pd | spd | spd_tde (live)
    # Gains: paper Table 2 mapped to SI. The paper's command is the drive's analog torque command in
    # volts; one volt is 11.875 N·m at the joint (3.8 N·m peak at 8 V full scale, x25 gear), so
    # kp, kd and m_bar are Table 2 x 11.875. kp_star (s^-2), kd_star (s^-1) and beta are unit-free.
    kp: [653.125, 653.125, 635.3125, 475.0]      # PD/SPD, N·m/rad  (55, 55, 53.5, 40 V/rad)
    kd: [5.9375, 5.9375, 5.34375, 2.96875]       # PD/SPD, N·m·s/rad (0.5, 0.5, 0.45, 0.25)
    beta: [0.15, 0.15, 0.15, 0.15]               # SPD and SPD-TDE cross-coupling
    kp_star: [4200.0, 4200.0, 4150.0, 4100.0]    # SPD-TDE, s^-2
    kd_star: [400.0, 400.0, 395.0, 390.0]        # SPD-TDE, s^-1
    m_bar: [0.007125, 0.007125, 0.007125, 0.007125]  # SPD-TDE, kg·m² (0.0006 V·s²/rad)
    delay_steps: 1              # L in samples (L = 5 ms)
    accel_filter_hz: 0.0        # low-pass on the measured q̈ for the TDE; 0 = off (paper)
    torque_limit: [95.0, 95.0, 95.0, 95.0]       # N·m at the joint (3.8 N·m x 25)
    state_timeout: 0.05         # s: joint state older than this at a tick -> zero torque
    reference_timeout: 0.0      # s after the plan's end until the reference counts as stale; 0 = hold the end
    blend_time: 0.1             # s over which a gain or law change blends from the old output (bumpless)
    reentry_time: 1.0           # s over which the reference blends from the held pose back into the plan after the drives were off
    wait_for_subscribers: 1     # lockstep: command subscribers (plant, recorder) before the first command
    realtime_priority: 50       # real time: SCHED_FIFO priority of every thread (0 = off; falls back to nice -10)
    realtime_cpu: 1             # real time: pin every thread to this CPU, the bridge's neighbour (-1 = any; README, Real-time scheduling)
    auto_enable: true           # ask the drive bridge for its first enable (/par4/start) once, when first active with a plan
    compute_backend: auto       # auto | python | compiled: the tick's implementation (same bits; auto = compiled if built)
    gain_check:                 # poses (theta = 0) where the gain check evaluates the model's M(q): a grid
      grid_x: [-0.12, 0.0, 0.12]    # around the paper's working circle (z = -0.5 m, radius 0.1 m)
      grid_y: [-0.12, 0.0, 0.12]
      grid_z: [-0.55, -0.5, -0.45]

fault_injector:
  ros__parameters:
    scenario: ""                # path to a scenario YAML (config/scenarios/*.yaml); "" = nominal
    publish_period: 0.5         # s, periodic re-publication of the fault state
    wait_for_subscribers: 1     # readers of the schedule (plant [+ recorder]) that have it before the node exits

plant:
  ros__parameters:
    clock_mode: lockstep        # lockstep | realtime (read-only)
    backend: sim                # sim (the simulator) | can (the cell's boards on a CAN bus: can.* below)
    internal_steps: 5           # integration sub-steps per period (1 kHz; 2nd-order scheme, par4_sim.model)
    dynamics_backend: auto      # auto | python | compiled: the integrator's implementation (same bits; auto = compiled if built)
    # x, y, z, theta: start at rest where the plan starts, the spin-up's start on the circle (eq. 38 at
    # omega t = -omega spin_up / 2 = -0.05 pi; test_trajectory holds the two together).
    initial_pose: [0.09876883405951378, -0.01564344650402309, -0.5, 0.0]
    watchdog_periods: 3         # periods without a valid command -> torque off, brakes on, latched (live, 1..20)
    wait_for_subscribers: [0, 0]  # tick 0 waits for this many joint_states, platform_pose subscribers (launchers set it)
    realtime_priority: 60       # real time: SCHED_FIFO priority of every thread (0 = off; falls back to nice -10)
    realtime_cpu: 0             # real time: pin every thread to this CPU, the controller's on 1 (-1 = any; README, Real-time scheduling)
    wait_for_faults: true       # lockstep: tick 0 waits for the fault injector's first state
    drive:
      torque_per_volt: 11.875   # N·m at the joint per volt of analog command
      command_full_scale: 8.0   # V
      command_bits: 12          # DAC resolution over +-full scale
      encoder_counts: 131072    # counts per motor revolution (17 bit, HG-KN43), x25 at the joint
      transport_delay_steps: 0  # periods between command and torque
      # The drive's own command watchdog: a latched command drives at most this many periods without a
      # fresh one, then torque is off until the next (so a killed bridge still leaves the robot unpowered).
      # Above the largest watchdog_periods (20), the plant node's own (primary) guard, so a watchdog
      # setting is always what acts while the node lives: 25 periods = 125 ms.
      command_timeout_periods: 25
      # As on the testbench, the run starts on the trajectory at rest with the servos holding the
      # platform: the first state reports their holding torque (G(q) on the DAC grid) as effort.
      start_held: true
    can:                        # backend can: the drive bridge to the cell's two STM32 boards (README, decisions: CAN)
      interface: socketcan      # python-can interface: socketcan on the cell; udp_multicast (host only) for the emulated cell
      channel: can0             # socketcan: the link; udp_multicast: "GROUP[:PORT]"
      bitrate: 1000000          # bit/s (socketcan: the link's own setting; used for the bus-load figures)
      dbc: ""                   # frame layout; "" = config/par4_cell.dbc
      response_timeout: 1.0     # s (wall clock): lockstep waits this long for a board's sample before it is lost
      max_lost_periods: 3       # consecutive periods without a board's sample that are tolerated; one more: torque off
      emulated: false           # the cell is par4's emulator: it gets the fault state (EMU_FAULT) and sends the true pose (EMU_POSE)
