"""The protocol fields every task of an arm shares (``push_block``, ``push_ball``,
``open_door``): the transcription's grid (thesis 4.12), the restitution law (4.19), the tool's
height bound and the cost weights of (5.14).  Configuration only: importing it needs no CasADi.
"""
from __future__ import annotations

from dataclasses import dataclass

from planners.schema import option


@dataclass(frozen=True)
class ArmTaskConfig:
    horizon: float = option(1.5, lo=0.1, hi=20.0, doc="time horizon T [s]")
    stages: int = option(40, lo=3, hi=400, doc="number of stages N")
    substeps: int = option(2, lo=1, hi=20, doc="semi-implicit Euler steps per interval")
    restitution: bool = option(True, doc="Newton's restitution law (4.19) on/off")
    epsilon_n: float = option(0.0, lo=0.0, hi=1.0, doc="restitution coefficient ε_N")
    min_tool_height: float = option(0.05, lo=0.0, hi=2.0, doc="lower bound on z_E [m]")
    # weights as the terminal ones: at most 1e6 (their squares of SI torques and speeds stay
    # far from float overflow and IPOPT's 1e19 "infinity")
    torque_weights: tuple[float, ...] = option((1, 1, 1, 1, 1), lo=0.0, hi=1e6,
                                               doc="diag R of (5.14)")
    velocity_weights: tuple[float, ...] = option((0, 0, 0, 1, 1), lo=0.0, hi=1e6,
                                                 doc="diag Q of (5.14)")
    max_contact_force: float = option(500.0, lo=1.0, hi=1e5, doc="upper bound on λ [N]")
    substep_gap: bool = option(True, doc="φ ≥ 0 also at the integrator's intermediate sub-step "
                                         "point q_{k+1} − h_s q̇_{k+1}, not only at the stages")

    def validate(self):
        """(field, what is allowed) of the first cross-field error, or None."""
        if len(self.torque_weights) != len(self.velocity_weights):
            return "velocity_weights", "needs as many entries as torque_weights"
        return None


@dataclass(frozen=True)
class DriveConfig:
    """The drives between the planned (commanded) torque τ and the torque on the joints:

        τ_applied = s ⊙ τ − τ_c ⊙ tanh(q̇ / v_ε) − b ⊙ q̇        (planners.tasks.drive)

    per actuated joint; an empty list is the ideal drive (s = 1, τ_c = b = 0: the model of the
    thesis, where the plan's τ is the joint torque).  Usually filled in from the calibration
    (calibration.friction: joint_coulomb, joint_viscous, torque_scale)."""

    joint_coulomb: tuple[float, ...] = option((), lo=0.0, hi=1000.0,
                                              doc="Coulomb friction τ_c per joint [N·m]")
    joint_viscous: tuple[float, ...] = option((), lo=0.0, hi=1000.0,
                                              doc="viscous friction b per joint [N·m·s/rad]")
    torque_scale: tuple[float, ...] = option((), lo=0.01, hi=100.0,
                                             doc="torque scale s per joint (applied/commanded)")

    def lengths_error(self, n_joints: int):
        """(field, message) of the first list that is neither empty nor one value per joint."""
        for name in ("joint_coulomb", "joint_viscous", "torque_scale"):
            n = len(getattr(self, name))
            if n not in (0, n_joints):
                return name, (f"{n} values: expected one per actuated joint ({n_joints}) or "
                              "none (the ideal drive)")
        return None
