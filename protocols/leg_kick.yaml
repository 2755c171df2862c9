# Thesis §4.4: a Capler-Leg-like planar leg (hip, knee actuated; body free along a vertical
# rail) kicks a ball so that it rolls to x = 0.6 m at T = 1.1 s; frictionless ground, the foot
# may not slide while on the ground; N = 40 as in the thesis.  No robot section: the leg is
# the task's own planar model (parameters in planners/tasks/leg_kick_config.py).
name: leg_kick
description: leg kicks ball (thesis §4.4), N = 40, T = 1.1 s

task:
  type: leg_kick
  horizon: 1.1                      # T [s]
  stages: 40                        # N
  substeps: 1                       # one Euler step per interval (§4.4)
  ball_start: 0.20                  # ball centre x [m]
  target_x: 0.60                    # [m]
  window: 0.01                      # [m]
  restitution: true                 # (4.19), ε_N = 0, on the foot–ball contact
  ground_restitution: false         # (4.19) on the ground too: no feasible plan from 6 seeds
  impact_speed: 0.3                 # a gap closes within a step at ≤ 0.3 m/s (push, not strike)

solver:
  hessian: exact
  schedule: [1.0e-3, 1.0e-5, 1.0e-7]
  two_stage: true                   # without (4.19) first, then with it (§6.1)
  restarts: 8
