# Thesis §4.2: a two-link finger of ellipse-shaped links turns a damped, unactuated ellipse
# from q3 = 0 to q3 = −π/2, at rest, in T = 2 s; h = 0.2 s (N = 11) as in the thesis.
# The task is its own robot (planar model, planners/planar.py): no robot section.
name: finger_ellipse
description: finger rolls ellipse (thesis §4.2), N = 11, h = 0.2 s

task:
  type: finger_ellipse
  horizon: 2.0                      # T [s]
  stages: 11                        # N: h = T/(N−1) = 0.2 s (thesis); e.g. 41 for a finer grid
  substeps: 1
  target_angle: -1.5707963267948966 # q3_N [rad], with q̇3_N = 0
  window: 0.01                      # [rad]
  object_damping: 0.002             # c [N·m·s/rad]
  restitution: false                # §4.2 used the original CIO (4.5)

solver:
  hessian: exact
  schedule: [1.0e-3, 1.0e-5, 1.0e-7]
  restarts: 8
