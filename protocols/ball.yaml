# Thesis §5.3.2 (ANYpulator-Ball): push a ball R = 0.11 m, m = 0.43 kg so that it rolls 0.40 m
# along θ_desired = 0 (−y of {I}) within T = 1.5 s, final speed ≤ 1 m/s.
# Placement: the ball centre starts where exp2's block does, (0, −0.665) in {I}; from exp2's
# q_start the tool centre is at (0, −0.418, 0.145); it strikes at c − (R + r_tool) n =
# (0, −0.530) at z_E = R (5.36), 11 cm ahead and 3.5 cm lower: room to swing, well inside the
# ANYpulator's reach (checked by planning: tests/test_ball.py, one strike, ball at its target).
name: ball
description: ANYpulator-ball push, 0.40 m at θ = 0 (thesis §5.3.2)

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
    # rolling without slip on a table down to μ 0.48 (the μ_s −20 % trials): every planned λ ≤
    # 7/2 μ m g = 7.09 N (planners.objects.ball.no_slip_force).  Unbounded, the seed-0 plan
    # strikes once at stage 19 with 8.24 N and the μ −20 % trials skid (NMPC 7/20).  With the
    # bound the plan depends on the guess (solver.seed_offset below); on 12-stage sqp_rti_gn
    # NMPC (bench_mpc, trials per row none/impulse/displaced/μ ±20 %/delay; 10, guess 11: 20):
    #   guess 0:  stage 6 (0.23 s), 4.97 N — impulse at 0.15 s 2/10 (too soon after it);
    #   guess 11: stage 12 (0.46 s), 6.09 N, objective 0.1004 — 20/20 in every row, error ≤
    #             19 mm (trials 20–39: 20/20 except displaced 19/20); lab sim 15 mm;
    #   guess 19: stage 12 too but another optimum (0.1112) — impulse 4/10, displaced 5/10;
    #   guess 13 (stage 10): none 0/10; guess 14 (stage 13): impulse 2/10 (the optimum counts);
    #   guess 1:  stage 15, 6.85 N — delay 0/10, displaced 7/10 (no headroom under the bound
    #             for a strike the NMPC moves one stage later);
    #   warm from the unbounded plan: stages 18–19, 1.13 + 7.05 N — NMPC 0/10 even undisturbed.
    table_friction: 0.48
  displacement: 0.40                # [m]
  direction: 0.0                    # θ_desired [rad]: rolls along −y of {I}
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
  seed_offset: 11                   # the guess of the stage-12 strike (task.ball.table_friction)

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
