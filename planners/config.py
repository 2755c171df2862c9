"""Protocol sections ``robot`` and ``solver``: configuration only (no CasADi, no pinocchio).

Kept apart from planners.problem so that validating a protocol imports only the schema;
planners.problem re-exports both classes.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from planners.constants import REPO
from planners.schema import option

#: ε ladder for φλ ≤ ε and the other products; the last rung is what the residual checks see.
DEFAULT_SCHEDULE = (1e-3, 1e-5, 1e-7)
#: NLP solvers of the contact-mode re-solve (cold starts and the relaxed MPCC use IPOPT)
METHODS = ("ipopt", "fatrop", "sqp")


@dataclass(frozen=True)
class RobotConfig:
    urdf: str = option("data/robots/anypulator.urdf", doc="URDF path (relative to the repository)")
    actuated_joints: tuple[str, ...] = option(("J1", "J2", "J3", "J4", "J5"))
    locked_joints: dict[str, float] = option(default_factory=lambda: {"J6": 0.0})
    tool_frame: str = option("tool_frame")
    tool_radius: float = option(0.025, lo=0.0, hi=0.5, doc="radius of the tool's spherical head [m]")
    # Limits per actuated joint, or one number for all; left out: the URDF's.  The URDF's
    # limits are a ceiling: a protocol may ask for less, never for more (build_robot checks).
    velocity_limit: float | tuple[float, ...] | None = option(
        None, lo=0.01, hi=1000.0, doc="|q̇| limit [rad/s] (§5.2); default the URDF's velocity")
    torque_limit: float | tuple[float, ...] | None = option(
        None, lo=0.01, hi=10000.0, doc="|τ| limit [N·m] (§5.2); default the URDF's effort")
    q_min: tuple[float, ...] | None = option(
        None, doc="lower position limit per actuated joint [rad]; default the URDF's")
    q_max: tuple[float, ...] | None = option(
        None, doc="upper position limit per actuated joint [rad]; default the URDF's")
    q_start: tuple[float, ...] = option((0.0, -1.2, 2.5, -1.05, 0.0),
                                        doc="start configuration of the actuated joints [rad]")

    def validate(self):
        if not self.actuated_joints:
            return "actuated_joints", "needs at least one joint"
        n = len(self.actuated_joints)
        for name in ("q_start", "velocity_limit", "torque_limit", "q_min", "q_max"):
            value = getattr(self, name)
            if isinstance(value, tuple) and len(value) != n:
                return name, f"needs one value per actuated joint ({n}), got {len(value)}"
        if self.q_min is not None and self.q_max is not None and any(
                lo >= hi for lo, hi in zip(self.q_min, self.q_max)):
            return "q_max", "every entry must be above the same joint's q_min"
        return None

    def urdf_path(self) -> Path:
        p = Path(self.urdf)
        return p if p.is_absolute() else REPO / p


@dataclass(frozen=True)
class SolverConfig:
    method: str = option(
        "ipopt", choices=METHODS,
        doc="NLP solver of the contact-mode (warm) re-solves: ipopt (IPOPT + MUMPS), or fatrop "
            "(structure-exploiting interior point on the same NLP and compiled stage functions; "
            "experimental), or sqp (planners.backends.sqp: SQP with HPIPM QPs on the declared OCP structure; "
            "experimental); see bench/RESULTS.md; cold starts always use IPOPT + homotopy")
    hessian: str = option("exact", choices=("exact", "limited-memory"))
    schedule: tuple[float, ...] = option(DEFAULT_SCHEDULE, lo=0.0, hi=10.0,
                                         doc="relaxation ε ladder of the homotopy")
    two_stage: bool = option(False, doc="solve without restitution first, then with (§6.1)")
    restarts: int = option(8, lo=1, hi=1000, doc="multi-start attempts before giving up")
    time_budget_s: float = option(600.0, lo=1.0, hi=1e6, doc="wall-time budget for all attempts")
    noise: float = option(1.0, lo=0.0, hi=100.0, doc="scale of the random guess perturbation")
    seed_offset: int = option(
        0, lo=0, hi=10**9,
        doc="added to every caller's seed of the random initial guesses (`lab plan/run/mpc "
            "--seed s` draws from s + seed_offset): a protocol whose seed-0 guess leads to a "
            "plan it should not run names the guess that leads to the one it should")
    max_iter: int = option(1500, lo=10, hi=100000, doc="IPOPT iterations per solve")
    land_tolerance: float = option(
        0.02, lo=0.0, hi=10.0,
        doc="a solved plan whose outcome (the task's final signals) ends farther than this "
            "from the requested target (in their units: m for positions, rad for angles) is "
            "kept only if no restart lands closer (a warm re-solve can stop in a local "
            "optimum of its old contact mode)")

    def validate(self):
        if not self.schedule:
            return "schedule", "needs at least one relaxation ε, e.g. [1.0e-3, 1.0e-5, 1.0e-7]"
        if any(b >= a for a, b in zip(self.schedule, self.schedule[1:])):
            return "schedule", f"must decrease strictly (a homotopy ε → 0), got {list(self.schedule)}"
        return None
