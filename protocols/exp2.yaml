# Experiment 2 of thesis §6.2: push the 1.4 kg block by 0.6 m from the common start.
# (In the thesis this experiment showed a longer contact of about 8 stages.)
name: exp2
description: ANYpulator-block push, block displacement 0.6 m (thesis §6.2, experiment 2)

robot:
  urdf: data/robots/anypulator.urdf
  actuated_joints: [J1, J2, J3, J4, J5]
  locked_joints: {J6: 0.0}          # 5-DOF model of §5.2
  tool_frame: tool_frame
  tool_radius: 0.025                # spherical head of the push tool [m]
  velocity_limit: 12.0              # [rad/s] §5.2
  torque_limit: 30.0                # [N·m] §5.2
  q_start: [0.0, -1.2, 2.5, -1.05, 0.0]   # [rad]: tool 15 cm behind the block face

task:
  type: push_block
  block:
    size: [0.23, 0.23, 0.29]        # length along the push, width, height [m]
    mass: 1.4                       # [kg]
    mu_s: 0.13                      # identified in §6.1
    start: [0.0, -0.665]            # block centre in {I} [m]
    yaw: 0.0                        # pushes along -y of {I}
  displacement: 0.6                  # [m]
  window: 0.10                      # target window half-width [m] (x_desired ± 10 cm)
  horizon: 1.5                      # T [s]
  stages: 40                        # N
  substeps: 2                       # semi-implicit Euler steps per interval (§6.1)
  restitution: true                 # Newton's law (4.19), ε_N below
  epsilon_n: 0.0
  substep_gap: true                 # φ ≥ 0 also at the intermediate Euler sub-step point
  min_tool_height: 0.05             # [m]
  terminal_weight: 1000.0           # [1/m²] pulls the plan to the window centre

solver:
  hessian: exact                    # or limited-memory
  schedule: [1.0e-3, 1.0e-5, 1.0e-7]  # relaxation homotopy on the complementarity products
  restarts: 8

sim:                                # the simulated rig (pybullet)
  physics_rate_hz: 1000.0
  block_model: free                 # a rigid box on the table (it can tip)
  randomization:
    force_noise: 0.5                # F/T sensor noise σ [N]

rig:
  kind: sim                         # sim: pybullet behind emulated CAN drives + F/T; or hardware
  drive_ids: [1, 2, 3, 4, 5]        # CAN id per actuated joint
  can_interface: socketcan          # hardware only
  buses:                            # 5 drives at 1 kHz need two 1 Mbit/s channels (bus load)
    - {channel: can0, drives: [J1, J2, J3]}
    - {channel: can1, drives: [J4, J5]}
  watchdog_cycles: 20               # replies missed in a row before the safe state (20 ms at
                                    # 1 kHz): the emulated rig on this 2-vCPU VM misses 5 in a
                                    # row now and then (bench/RESULTS.md, 2026-12-24)
  ft_address: 192.168.1.1           # ATI Net F/T (hardware only)

calibration: data/calibration/friction.yaml   # μ_s of the block on this table (§6.1)

steps:                              # the procedure of §6.1–6.2, in this order
  - friction                        # use the calibration (or stop: run `lab friction-id`)
  - plan                            # solve, or reuse the cached plan of this protocol+calibration
  - place_block                     # IK to the block's start face, operator places the block
  - time_scaling:                   # the plan without the block at k = 4 … 1, (6.6)
      ladder: [4.0, 3.0, 2.0, 1.5, 1.25, 1.0]
      max_tracking_error_rad: [0.25]
  - execute:                        # 3 experiments × 5 repetitions in the thesis
      repetitions: 5
      randomization:                # simulation: seeded by `seed`, uniform within ± these
        mu_s: 0.01                  # friction coefficient
        mass: 0.02                  # [kg]
        placement: 0.005            # block placement error, x and y [m]
        yaw: 0.01                   # placement yaw error [rad]
  - report

mpc:                                # `lab mpc` (issue 11): NMPC + PD in closed loop
  # The thesis's NMPC gains (k_p = 5, k_d = 0.1, §5.4, its Simulink example) are too soft for
  # the block's multi-strike push in pybullet: with them the tool slid 2.5 cm along the face
  # and struck 1.67 N·s (plan 0.63) in the last strike, NMPC 2/5 displaced (bench/RESULTS.md,
  # issue 11).  With the open loop's gains (Fig. 5.17's k_p ≈ 20, k_d ≈ 1) the NMPC + PD
  # tracks its own strikes: 20/20 displaced at 0.036 m mean against the open loop's 0.064 m.
  kp: 20.0                          # [N·m/rad]
  kd: 1.0                           # [N·m·s/rad]
