# Thesis §4.4: a Capler-Leg-like planar leg (hip, knee actuated; body free along a vertical
# rail) kicks a ball so that it rolls to x = 0.6 m at T = 1.1 s; frictionless ground, the foot
# may not slide while on the ground; N = 40 as in the thesis.  No robot section: the leg is
# the task's own planar model (parameters in planners/tasks/leg_kick_config.py).
#
# Against the independent forward sim (lab/planar_sim.py), measured on seed-0 plans:
#   one Euler step, impact_speed 0.3, no force cap (the thesis's §4.4 grid): the kick is one
#     4.6 N interval; sim ball 0.55 m/s vs 0.43 planned, ends +10.5 cm; 170 s, 8 attempts;
#   + max_ball_force 1.5 N, impact_speed 0.1 (a push over 4 intervals): +4.4 cm, 129 s;
#   + substeps 2 (this protocol): −4.9 cm, 32 s (3 attempts).
#   then (the sim's ground given Coulomb friction μ = 1, the physical model of the plan's
#   no-slip foot; hip/knee gains (50, 1)): seed 0 +8.2 cm (frictionless with gains (20, 0.5):
#   −4.9 cm; μ = 1 with (20, 0.5): −26.6 cm); seed 1 0.0 mm (within 4.7 mm all the way);
#   seed 2's plan is infeasible.  Plan-side, from seed 0: max_contact_force 30, 45, 70 N,
#   substeps 4, a lift-off speed bound λ_g,k (v_l − γ_g,k+1) ≥ 0 with v_l 0.2, 0.5 m/s: none
#   solved.
# Open: the plans push off the ground impulsively (λ_g up to 100 N in one interval and the foot
# leaving at 1–1.5 m/s at the next stage), which the inelastic ground of the sim does not give
# back, so the leg reaches the ball 2–3 intervals early; (4.19) on the ground as well
# (ground_restitution) stopped infeasible from all 8 seeds (N = 40, substeps 1 and 2).
# Tried next (seed 0 unless noted; none reproduced within 1 cm, nothing of it kept):
#   λ_g,k φ_g,k+1 = 0 (the interval's ground force needs the foot down at its end, relaxed like
#     (4.2)): infeasible from 8 seeds; from the seed-1 plan as warm start the stage without
#     (4.19) solves, the stage with (4.19) on the ball does not (3000 iterations);
#   λ_g,k (φ_g,k+1 − 5 mm) ≤ 0: stage 1 solves, stage 2 infeasible (always on or staged);
#   λ_g,k φ_g,k+1 ≤ E (a bound on the work of a ground force across the gap): E 0.05 J
#     infeasible; with a hop-shaped initial guess and one stage: E 0.01 J sim +3.1 cm
#     (seed 2 −0.8 cm, seed 1 infeasible), 0.05 J −4.6 cm, 0.2 J +9.8 cm;
#   hop-shaped guess and one stage, substeps 4: solves in 5–9 s (seed 0: 1393 iterations),
#     sim +1.4 cm (seeds 0, 2: the same plan), seed 1 −9.8 cm; with E 0.01 J +4.6, +4.5,
#     −2.0 cm; substeps 8: +4.6 cm (E 0.01 J: +3.0 cm);
#   a bound on the gap between one Euler step and the sub-stepped step (3 mm / 0.03 rad,
#     8 mm / 0.08 rad): infeasible from 8 seeds;
#   λ_g,k φ_g,k+1 ≤ 1e-4 J (≈ the product = 0) with the hop-shaped guess, one stage:
#     substeps 4: seeds 0/1/2 +0.6/+2.7/+4.2 cm (seed 0's within −1.5 … +2.2 cm for ±20 %
#     gains, seeds 1/2 offset by +2.5 … +5.3 cm at every such gain); substeps 8: seed 0
#     > 250 s unsolved, seeds 1 and 2 one plan, +4.1 cm.
#   Measured on the plans: re-integrating each interval's τ_k, λ_k at 1 ms departs from the
#   plan's 2-sub-step state by up to 0.14 rad (knee) and 9 rad/s per interval where the light
#   shank flicks; the sim's end is sensitive to the gains: seed 1's plan −1.3 … +1.6 cm for
#   K_p 40–60, K_d 0.8–1.2, seed 0's −6.4 … +19.8 cm (the 1 mrad start noise: ≤ 3.1 mm).
#   In the push-off stance the sim's ground force runs 3–5 N above the plan's λ_g and the body
#   leaves the ground 0.1–0.2 m/s faster than planned (seed 1's plan, the sub-step-4 plans);
#   a candidate cause, not tested: the sub-stepped Euler positions run ahead of the linearly
#   interpolated velocities by (n+1)/(2n) against ½ of h Δq̇, so tracking (4.15)'s q_opt drives
#   the leg faster than q̇_opt.
# Measured since (sim end − plan end, gains (50, 1) unless a range over K_p 40–60 × K_d 0.8–1.2):
#   that candidate, q_ref the integral of the linear q̇_ref: seed 0 +0.5 cm at (50, 1) but
#     −23.9 … +32.3 cm over the gain range (linear (4.15): −7.0 … +22.0), seed 1 −1.5 … +1.9
#     (linear −1.6 … +1.9): not a cause, not kept;
#   seed 1's plan has the lower cost (0.1143 against seed 0's 0.1226; one stance push of ≤ 48 N,
#     the kick in flight) but takes 25536 iterations (137 s); seed 2 infeasible (171 s);
#   max_contact_force 50 N from seed 0: infeasible (17020 iterations, 102 s);
#   shank 0.25 kg (segment_masses [0.3, 0.25]): seed 0 solved (15670 iterations, 89 s), sim
#     −11.2 cm, −20.8 … +8.9 cm over the gain range; seed 1 infeasible.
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
  restarts: 8
  max_iter: 3000
