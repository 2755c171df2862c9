# Thesis §5.3.2 (ANYpulator-Ball): push a ball R = 0.11 m, m = 0.43 kg so that it rolls 0.40 m
# along θ_desired = −π/6, i.e. along (sin θ, −cos θ) = (−0.5, −0.866) of {I}, within T = 1.5 s,
# final speed ≤ 1 m/s.  Placement: the same start as protocols/ball.yaml, ball centre (0, −0.665)
# where exp2's block starts; the strike point is then c − (R + r_tool) n = (0.068, −0.548) at
# z_E = R (5.36), 7 cm to the side of and 13 cm ahead of the tool at exp2's q_start — inside the
# ANYpulator's reach (checked by planning: tests/test_ball.py).
name: ball_30
description: ANYpulator-ball push, 0.40 m at θ = −π/6 (thesis §5.3.2)

robot:
  urdf: data/robots/anypulator.urdf
  actuated_joints: [J1, J2, J3, J4, J5]
  locked_joints: {J6: 0.0}          # 5-DOF model of §5.2
  tool_frame: tool_frame
  tool_radius: 0.025                # spherical head of the push tool [m]
  velocity_limit: 12.0              # [rad/s] §5.2
  torque_limit: 30.0                # [N·m] §5.2
  q_start: [0.0, -1.2, 2.5, -1.05, 0.0]   # [rad]: as exp2

task:
  type: push_ball
  ball:
    radius: 0.11                    # R_ball [m]
    mass: 0.43                      # [kg]
    start: [0.0, -0.665]            # ball centre in {I} [m]
    # table_friction: no bound λ ≤ 7/2 μ m g here (so the μ_s −20 % trials skid).  On ball.yaml
    # the bound 0.48 passes every NMPC trial row only with the guess of a stage-12 strike
    # (solver.seed_offset 11, bench/RESULTS.md issue 11); along θ = −π/6 not measured.
  displacement: 0.40                # [m]
  direction: -0.5235987755982988   # θ_desired = −π/6 [rad]: rolls along (−1/2, −√3/2) of {I}
  window: 0.02                      # success half-width around the target [m]
  horizon: 1.5                      # T [s]
  stages: 40                        # N (h = 38.5 ms; the thesis's NMPC quotes h = 38.7 ms)
  substeps: 2
  restitution: true                 # Newton's law (4.19), ε_N below
  epsilon_n: 0.0
  max_final_speed: 1.0              # [m/s] §5.3.2
  min_tool_height: 0.05             # [m]
  terminal_weight: 1000.0           # [1/m²] pulls the plan to the target

solver:
  hessian: exact
  schedule: [1.0e-3, 1.0e-5, 1.0e-7]
  restarts: 8

# The thesis's Gazebo gains, except the wrist (J4, J5) damped 3 instead of 1 N·m·s/rad: the
# strike is a fast wrist motion, and with Kd = 1 the tracked tool keeps pushing after the
# planned contact interval — in pybullet the ball got 5.6 % more impulse than planned along
# θ = −π/6 (22 mm past the target; seeds 0, 1, 4: 22, 22, 28 mm); with 3: 14, 14, 18 mm
# (θ = 0: 6, 6, 13 mm).  Measured with /tmp scripts recorded in bench/RESULTS.md (issue 10).
controller:
  kp: [20.0, 50.0, 50.0, 50.0, 50.0]
  kd: [10.0, 15.0, 15.0, 3.0, 3.0]

mpc:
  # the real-time iteration on a 12-stage window: 3.2 ms median per step, p99 ≤ 20 ms, no
  # missed deadline with measured latency, where IPOPT on 40 stages takes 131–365 ms and misses
  # every deadline (bench/RESULTS.md, issue 11; ipopt_branch stays the simulated-clock choice)
  solver: sqp_rti_gn
  horizon_stages: 12

rig:                                # the drives (lab run): 5 at 1 kHz need two 1 Mbit/s channels
  buses:
    - {channel: can0, drives: [J1, J2, J3]}
    - {channel: can1, drives: [J4, J5]}
