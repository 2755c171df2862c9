# The thesis's real set-up as far as it says (§5.1, §6.1, §6.2), and plausible magnitudes where
# it does not.  On the real arm the block always landed short and the error grew with the
# displacement (Fig 6.18); the thesis's own reading (§6.2): "we have underestimated the
# frictional effects", the tangential friction at the tool and the block's rotation from an
# off-centre contact.  This file is that reading, its main causes ones `lab identify` can
# measure (the floor's μ_k, the drives); the unidentifiable ones (tool friction, centre of
# mass, tilt) small but present.
description: ANYpulator + aluminium push tool + the 1.4 kg block on the lab floor (thesis ch. 6)

floor:
  # μ_s = 0.13 was identified by pull tests (§6.1) whose readings and spread were not
  # published; the thesis concludes friction was underestimated.  Real μ_s 25 % above it
  # (0.1625), kinetic μ_k = 0.96 μ_s = 0.156 (20 % above the planned 0.13): a slow pull reads
  # the breakaway of a block that has just been set down, a strike slides it at ~1 m/s over
  # floor dust and texture the pull never crossed.  A slide of length d shrinks by d·(1 − μ/μ_k)
  # (d = v²/2μg): the main reason the longer pushes fall shorter.
  mu_s_scale: 1.25
  mu_k_ratio: 0.96
  stribeck_speed: 0.02        # [m/s]: μ falls from μ_s to μ_k over the first cm/s of slip

tool:
  # the custom aluminium end-effector (Fig 5.4) on the block's face: the plan's tool is
  # frictionless (§6.1); aluminium on wood/cardboard μ ≈ 0.3.  It turns the block in the
  # strongest strike (exp1: yaw ≈ 1 rad in pybullet) — the rotation the thesis names.
  # Restitution left as planned (ε_N = 0): pybullet's multibody contact hardly applies one
  # (measured: no change at 0.3).
  friction: 0.3

object:
  # a hand-made block: centre of mass 5 mm off its centre line, so a centred strike turns it
  # (the rotation the thesis names as lost translational energy, §6.2)
  com_offset: [0.0, 0.005, 0.0]     # [m], {O} axes

drives:
  # ANYdrive series-elastic actuators (Fig 5.2) with their gearboxes: joint-side bearing
  # friction of a few tenths of N·m, viscous loss 0.1 N·m·s/rad (gearbox lubricant; ~1 N·m at
  # exp1's 9.6 rad/s on J3, where the PD loop has no time to make it up: both take the most
  # from the fastest strike, exp1), a spring-deflection torque estimate good to a few percent, a 14-bit joint encoder.  No
  # whole period of latency: the drive applies a CAN command within the period it arrives in,
  # and one period (1 ms) of delay makes exp2's J3 (planned at its 30 N·m limit) overshoot to
  # a 36 N·m reply at k = 1 and trip the rig's range check, where the thesis ran exp2.
  coulomb: [0.3]              # [N·m], every joint
  viscous: [0.1]              # [N·m·s/rad]
  torque_error: [0.02]        # applied = 1.02 × commanded
  latency_steps: 0            # [control periods of 1 ms]
  encoder_resolution: 3.835e-4   # 2π / 2^14 [rad]

ft:
  # the Net F/T on the tool: a bias (tared at start by the rig), 2 % gain error, and a
  # thermal drift of 0.01 N/s on the forces
  bias: [0.8, -0.5, 1.2, 0.02, -0.01, 0.01]
  scale_error: 0.02
  drift: [0.01, 0.01, 0.01, 0.0, 0.0, 0.0]

table:
  # a lab floor level to 0.1°: rising 2 mm/m against the push (−y)
  tilt: [-0.002, 0.0]         # [rad] about x, y of {I}
