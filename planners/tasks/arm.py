"""What every task of the arm (block, ball, door) sets up the same way from its robot model:
the weight check of (5.14), the start configuration, the tool's radius, the other links'
clearance capsules (planners.clearance), the robot coordinates' count and names, and the two
interval rows every tool contact has (the sub-step gap and Newton's law (4.19)).  A subclass
sets ``params`` (its ParamSet) and ``gap_p`` (φ(q, p)) before building constraints."""
from __future__ import annotations

import warnings

import numpy as np

from planners.clearance import Clearance, unguarded_links
from planners.ocp import INF, Constraint, bounded, complementarity
from planners.tasks import arm_cost


class ArmTask:
    def __init__(self, robot, config, q_start, tool_radius: float):
        arm_cost.check_weights(config, robot)
        self.robot, self.config = robot, config
        self.q_start = np.asarray(q_start, float)
        self.tool_radius = float(tool_radius)
        self.clearance = Clearance(robot)       # the other links' capsules, kept off the object
        bare = unguarded_links(robot.urdf_path, robot.tool_frame, self.clearance.capsules)
        if bare:    # said, not silently skipped: nothing keeps these links off the object
            warnings.warn(f"{robot.urdf_path}: links {', '.join(bare)} have no collision "
                          "primitive (sphere, cylinder or box; meshes are not read): the plan "
                          "does not keep them clear of the object, and pybullet cannot see "
                          "them touch it", stacklevel=2)
        self.nr = robot.nq
        self.joint_names = tuple(robot.joint_names)

    def _p(self, p, name: str):
        return p[self.params.index(name)]

    def tool_contact_rows(self, s, nxt, p, gamma_now, gamma_next) -> list[Constraint]:
        """The tool contact's rows on the interval [t_k, t_k+1], given its normal velocity γ at
        both ends: φ ≥ 0 at the last sub-step point (with ``substep_gap``), then Newton's
        restitution law through the transition function (4.19), λ_k (γ_k+1 + ε_N γ_k) = 0,
        switched by the parameter ``restitution`` (§6.1 solves without it first)."""
        c = self.config
        rows = []
        if c.substep_gap and c.substeps > 1:
            # Non-penetration at the integrator's sub-step point too: the last semi-implicit Euler
            # step is q_{k+1} = q' + h_s q̇_{k+1}, so q' is known exactly without another ABA.
            # Checked only at the stages, a plan could arrive at φ_k = 0 closing at 2 m/s, pass
            # ~2 cm through the face at t_k + h_s with λ_k = 0 and be back at φ_{k+1} = 0: an
            # impact the tracked arm does make, with 1.4–1.6x the planned impulse (the block).
            # (With substeps > 2 the earlier sub-step points stay unchecked.)
            hs = self._p(p, "h") / c.substeps
            rows.append(bounded("substep_gap", self.gap_p(nxt.q - hs * nxt.v, p), 0.0, INF))
        eps_n, on = self._p(p, "eps_n"), self._p(p, "restitution")
        rows.append(complementarity("restitution", on * s.lam[0] * (gamma_next + eps_n * gamma_now),
                                    ("lam",), two_sided=True))
        return rows
