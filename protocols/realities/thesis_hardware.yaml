# The thesis's real set-up as far as it says (§5.1, §6.1, §6.2), and plausible magnitudes where
# it does not.  On the real arm the block always landed short and the error grew with the
# displacement (Fig 6.18); the thesis's own reading (§6.2): "we have underestimated the
# frictional effects", the tangential friction at the tool and the block's rotation from an
# off-centre contact.  This file is that reading, nothing fitted to one number.
description: ANYpulator + aluminium push tool + the 1.4 kg block on the lab floor (thesis ch. 6)

floor:
  # μ_s = 0.13 was identified by pull tests (§6.1) whose readings and spread were not
  # published; the thesis concludes friction was underestimated.  Real μ_s 25 % above it
  # (0.16), kinetic μ_k = 0.9 μ_s = 0.146 (12 % above the planned 0.13): a pull test reads the
  # breakaway of a block pulled slowly, a strike slides it at ~1 m/s.
  mu_s_scale: 1.25
  mu_k_ratio: 0.9
  stribeck_speed: 0.02        # [m/s]: μ falls from μ_s to μ_k over the first cm/s of slip

tool:
  # the custom aluminium end-effector (Fig 5.4) on the block's face: the plan's tool is
  # frictionless (§6.1); aluminium on wood/cardboard μ ≈ 0.3.  Restitution left as planned
  # (ε_N = 0): pybullet's multibody contact hardly applies one (measured: no change at 0.3).
  friction: 0.3

object:
  # a hand-made block: centre of mass 5 mm off its centre line, so a centred strike turns it
  # (the rotation the thesis names as lost translational energy, §6.2)
  com_offset: [0.0, 0.005, 0.0]     # [m], {O} axes

drives:
  # ANYdrive series-elastic actuators (Fig 5.2): joint-side bearing friction of a few tenths
  # of N·m, a little viscous loss, a spring-deflection torque estimate good to a few percent,
  # one control period from command to torque on the CAN bus, a 14-bit joint encoder.
  coulomb: [0.3]              # [N·m], every joint
  viscous: [0.1]              # [N·m·s/rad]
  torque_error: [-0.03]       # applied = 0.97 × commanded
  latency_steps: 1            # 1 ms at 1 kHz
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
