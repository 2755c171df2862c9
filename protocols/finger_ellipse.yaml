# Thesis §4.2: a two-link finger of ellipse-shaped links turns a damped, unactuated ellipse
# from q3 = 0 to q3 = −π/2, at rest, in T = 2 s.  The task is its own robot (planar model,
# planners/planar.py): no robot section.
#
# Grid: the thesis's h = 0.2 s (stages: 11, substeps: 1) plans (tests/test_planar.py), but its
# one Euler step per 0.2 s is no model of the finger's physics: integrating the planner's own
# equations (planned τ and λ held) at 1 ms over one interval lands up to 1.9 rad from the plan's
# next stage, and the forward simulation ends 1.07 rad from the plan.  At h = 0.05 s with one
# step that is still 0.32 rad (sim 0.08–0.20 rad off); with 4 semi-implicit Euler sub-steps per
# interval (12.5 ms) 0.13 rad, and the forward sim ends 0.018 rad from the plan (≤ 0.05 rad).
name: finger_ellipse
description: finger rolls ellipse (thesis §4.2), N = 41 (h = 0.05 s), 4 sub-steps

task:
  type: finger_ellipse
  horizon: 2.0                      # T [s]
  stages: 41                        # N: h = T/(N−1) = 0.05 s (the thesis: 11, h = 0.2 s)
  substeps: 4                       # semi-implicit Euler steps per interval (12.5 ms)
  target_angle: -1.5707963267948966 # q3_N [rad], with q̇3_N = 0
  window: 0.05                      # [rad]: success box = issue 10's 0.05 rad match of the forward sim (the plan ends exactly at the target: a bound)
  object_damping: 0.002             # c [N·m·s/rad]
  restitution: true                 # (4.19), ε_N = 0: no separating speed after a push (§4.3)

solver:
  hessian: exact
  schedule: [1.0e-3, 1.0e-5, 1.0e-7]
  restarts: 8
