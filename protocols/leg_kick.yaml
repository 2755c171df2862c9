# Thesis §4.4: a Capler-Leg-like planar leg (hip, knee actuated; body free along a vertical
# rail) kicks a ball so that it rolls to x = 0.6 m at T = 1.1 s; frictionless ground, the foot
# may not slide while on the ground; N = 40 as in the thesis.  No robot section: the leg is
# the task's own planar model (parameters in planners/tasks/leg_kick_config.py).
#
# Against the independent forward sim (lab/sim/planar_sim.py, hip/knee gains (50, 1), Coulomb
# ground μ = 1): this protocol's plan (solver.seed_offset below) ends 0.02 mm from the plan's
# ball position and stays within 4.7 mm of it all the way.  How the settings below were found
# (sub-steps, the pushing kick, the force cap) and every variant tried: bench/RESULTS.md,
# "The leg kicks the ball" (issue 10).
name: leg_kick
description: leg kicks ball (thesis §4.4), N = 40, T = 1.1 s, 2 sub-steps, a pushing kick

task:
  type: leg_kick
  horizon: 1.1                      # T [s]
  stages: 40                        # N
  substeps: 2                       # semi-implicit Euler steps per interval (§4.4: one)
  ball_start: 0.20                  # ball centre x [m]
  target_x: 0.60                    # [m]
  window: 0.01                      # [m]
  restitution: true                 # (4.19), ε_N = 0, on the foot–ball contact
  ground_restitution: false         # (4.19) on the ground too: infeasible from 8 seeds
  impact_speed: 0.1                 # a gap closes within a step at ≤ 0.1 m/s (push, not strike)
  max_ball_force: 1.5               # [N]: the 0.15 N·s kick spread over ≥ 4 intervals

solver:
  hessian: exact
  schedule: [1.0e-3, 1.0e-5, 1.0e-7]
  two_stage: true                   # without (4.19) first, then with it (§6.1)
  # 16 starts: on another machine (BLAS, CPU) the same guesses can end elsewhere — on one, seed
  # 1's attempts 0–5 found no feasible point and attempt 6 gave a plan that reproduces (issue
  # 22) — and the planner keeps going until a plan passes the forward-sim check inside planning
  restarts: 16
  # the starts, not the clock, bound the search: with the default 600 s budget an uncompiled
  # (CIO_COMPILE=0) solve on a loaded 2-core machine stopped after start 3, before the start
  # that reproduces (6 here) — an outcome that depended on the machine's speed
  time_budget_s: 3600
  max_iter: 3000
  # The leg's MPCC has few solutions reachable from the random guesses, and they differ in how
  # they kick (the protocol's multi-start, seeds 0–6 of `lab plan --seed`, bench/RESULTS.md,
  # "The leg's guesses"): seed 0's plan (objective 0.1226; a 101 N one-interval push-off) ends
  # the forward sim +8.2 cm from the plan, seed 6's (0.1907) +7.5 cm, seeds 2–5 find no feasible
  # point in 8 attempts; seed 1's (0.1143, the lowest; one stance push ≤ 48 N, the kick in
  # flight) ends within 3.1 mm over the sim's start noise.  So the protocol starts there.  The
  # check inside planning (lab.plan_check) is what makes the choice safe: a plan that does not
  # reproduce in the forward sim is never returned as solved, whichever guess it came from.
  seed_offset: 1
