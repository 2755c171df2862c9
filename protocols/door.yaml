# ANYpulator-door problem of thesis §5.3.1: push a hinged door open into a final range.
#
# Placement (the thesis's Fig 5.6 gives no numbers; this one is where the ANYpulator reaches):
# the arm's base is at the origin of {I} and at q_start its tool is at (0, −0.418, 0.145) m,
# pointing along −y.  The door stands on the floor (z = 0) in front of it, closed along the x
# axis of {I} (yaw 0: face normal −y, the robot on the +y side), with its vertical hinge axis at
# (0.6, −0.55) m (mid-thickness of the hinged edge) and its free edge at x = 0.6 − 0.8 = −0.2 m.
# The pushed face is the plane y = −0.525 m: the tool's head starts 8.2 cm in front of it, in
# front of the door at ψ = 0.6 m from the hinge (three quarters of the width out, near the free
# edge), and opening the door turns the face away from the robot (towards −y).  Pushing there
# takes the least force; the contact point then moves on a circle of 0.6 m around the hinge,
# inside the arm's reach (≈ 0.78 m from the shoulder) for the first ~0.4 rad of the swing, after
# which the door coasts, braked only by its hinge damping.
name: door
description: ANYpulator opens a hinged door (thesis §5.3.1)

robot:
  urdf: data/robots/anypulator.urdf
  actuated_joints: [J1, J2, J3, J4, J5]
  locked_joints: {J6: 0.0}          # 5-DOF model of §5.2
  tool_frame: tool_frame
  tool_radius: 0.025                # spherical head of the push tool [m]
  velocity_limit: 12.0              # [rad/s] §5.2
  torque_limit: 30.0                # [N·m] §5.2
  q_start: [0.0, -1.2, 2.5, -1.05, 0.0]   # [rad]: tool 8.2 cm in front of the door face

task:
  type: open_door
  door:
    size: [2.0, 0.8, 0.05]          # height l, width w, depth d [m] (§5.3.1)
    mass: 15.0                      # [kg]
    damping: 3.0                    # hinge damping c [N·m·s/rad]
    hinge: [0.6, -0.55]             # hinge axis x y in {I} [m] (see the placement above)
    yaw: 0.0                        # closed door along x of {I}, face normal −y
  horizon: 1.5                      # T [s]
  stages: 30                        # N
  substeps: 2                       # semi-implicit Euler steps per interval
  restitution: true                 # Newton's law (4.19), ε_N below
  epsilon_n: 0.0
  substep_gap: true
  min_tool_height: 0.05             # [m] (§5.3.1)
  theta_range: [0.0, 1.4707963267948966]       # 0 ≤ θ_k ≤ π/2 − 0.1
  theta_rate_max: 6.283185307179586            # |θ̇_k| ≤ 2π
  final_theta: [0.9707963267948966, 1.4707963267948966]   # θ_N ∈ [π/2 − 0.6, π/2 − 0.1]
  final_rate: [0.0, 0.5]            # θ̇_N ∈ [0, 0.5] rad/s
  terminal_weight: 100.0            # [1/rad²] pulls θ_N and the rest angle to the middle
  max_contact_force: 200.0          # [N] upper bound on λ

solver:
  hessian: exact
  schedule: [1.0e-3, 1.0e-5, 1.0e-7]
  restarts: 8
  # the plan's θ_N lands where the final range and the coast bound leave room (≈ 1.0 rad),
  # not on the range's middle (1.22 rad): any solved plan inside the window [rad] is accepted
  land_tolerance: 0.25

sim:
  physics_rate_hz: 1000.0
  # after T the door coasts (θ̇_N ≤ 0.5 rad/s) and its hinge damping stops it with the time
  # constant I/c = 1.07 s: from 0.35 rad/s to the rest speed (1 mm/s at the free edge) takes
  # ≈ 6 s, so the settle cap is raised from 3 s
  max_settle_s: 8.0

rig:                                # the drives (lab run): 5 at 1 kHz need two 1 Mbit/s channels
  buses:
    - {channel: can0, drives: [J1, J2, J3]}
    - {channel: can1, drives: [J4, J5]}
