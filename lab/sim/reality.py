"""Realities: a simulated world that is not the planner's model (issue 25).

A reality file ``protocols/realities/NAME.yaml`` says how the simulated rig differs from the
model the plan was made with: friction of the floor that depends on the slip speed, a tool that
rubs and bounces, an object heavier or off-centre, drives with friction, a wrong torque constant,
latency and a coarse encoder, a biased drifting F/T sensor, a tilted table.  Every field defaults
to "no change": :data:`NOMINAL` is the planner's world.

Configuration only (planners.schema, no pybullet), like lab.protocol.config.  A reality never
reaches the planner: the plan and its physics check are made without it (lab.planning), only
the worlds that play the experiment take it — the simulated rig (lab.rig.rig.SimRig), `lab sim`,
`lab mpc` and a sweep's rows.  Where each part acts:

* ``floor``, ``tool``, ``object``, ``table``: in the pybullet world, every physics step
  (lab.sim.world_reality);
* ``drives``: :class:`drivers.real_drives.RealDrives`, a JointPlant between the drive emulators
  and the world;
* ``ft``: where the simulated rig makes the wrench the emulated Net F/T sends.

Friction is given relative to the world's μ_s (the task's, or a repetition's randomised value),
so a reality composes with the randomisation: μ_s,real = ``mu_s_scale`` · μ_s and
μ_k = ``mu_k_ratio`` · μ_s,real.
"""
from __future__ import annotations

import dataclasses

import hashlib
from dataclasses import dataclass, field, fields
from pathlib import Path

from planners.config import REPO
from planners.schema import ConfigError, option, parse
from planners.textfile import load_yaml


@dataclass(frozen=True)
class Floor:
    """Object–table friction as a function of the slip speed v (Stribeck, if ``stribeck_speed``):
    μ(v) = μ_k + (μ_s − μ_k)·exp(−(v/v_s)²); with v_s = 0, μ_s below ``stick_speed`` and μ_k
    above it.  Set on the object every physics step from its slip speed."""

    mu_s_scale: float = option(1.0, lo=0.1, hi=10.0,
                               doc="real static μ_s over the protocol's task.block.mu_s (a "
                                   "calibration never moves the real table; the repetition's "
                                   "randomization applies around it)")
    mu_k_ratio: float = option(1.0, lo=0.0, hi=10.0,
                               doc="kinetic μ_k over the real μ_s; at most 1 (1: one Coulomb μ, "
                                   "as planned)")
    stribeck_speed: float = option(0.0, lo=0.0, hi=10.0,
                                   doc="v_s of the Stribeck curve [m/s]; 0: a step from μ_s to "
                                       "μ_k at stick_speed")
    stick_speed: float = option(1e-3, lo=1e-6, hi=0.1,
                                doc="slip speed below which the object sticks (μ_s) when "
                                    "stribeck_speed is 0 [m/s]")

    def validate(self):
        if self.mu_k_ratio > 1.0:
            return "mu_k_ratio", (f"{self.mu_k_ratio:g}: μ_k = mu_k_ratio·μ_s must not exceed "
                                  "μ_s; allowed between 0 and 1")
        return None


@dataclass(frozen=True)
class Tool:
    """Tool–object contact.  The plan assumes a frictionless tool and its ε_N."""

    friction: float | None = option(None, lo=0.0, hi=2.0,
                                    doc="tool–object Coulomb μ; default sim.tool_friction's "
                                        "world (0: frictionless, as planned)")
    restitution: float | None = option(None, lo=0.0, hi=1.0,
                                       doc="tool–object coefficient of restitution; default "
                                           "the world's 0 (inelastic)")


@dataclass(frozen=True)
class ObjectReality:
    """The object as it is: m_real = mass_scale·m + mass_offset (m: the task's or the
    repetition's mass), its inertia scaled, its centre of mass moved."""

    mass_scale: float = option(1.0, lo=0.1, hi=10.0, doc="real mass over the world's")
    mass_offset: float = option(0.0, lo=-10.0, hi=10.0, doc="added to the scaled mass [kg]")
    inertia_scale: float = option(1.0, lo=0.1, hi=10.0,
                                  doc="rotational inertia over the uniform box's of the mass")
    com_offset: tuple[float, float, float] = option((0.0, 0.0, 0.0), lo=-0.5, hi=0.5, length=3,
                                                    doc="centre of mass from the body's centre, "
                                                        "{O} axes [m]")


@dataclass(frozen=True)
class Drives:
    """The joint drives between the command and the joint (drivers.real_drives.RealDrives):
    τ_joint = (1 + e)·τ_cmd(t − latency) − τ_c·sign(q̇) − b·q̇.  Per-joint lists take one value
    per actuated joint or one for all; empty: none."""

    coulomb: tuple[float, ...] = option((), lo=0.0, hi=100.0,
                                        doc="Coulomb joint friction τ_c per joint [N·m]")
    viscous: tuple[float, ...] = option((), lo=0.0, hi=100.0,
                                        doc="viscous joint friction b per joint [N·m·s/rad]")
    torque_error: tuple[float, ...] = option((), lo=-0.5, hi=0.5,
                                             doc="torque-constant error e per joint: applied "
                                                 "= (1 + e)·commanded")
    latency_steps: int = option(0, lo=0, hi=1000,
                                doc="command-to-torque delay in plant steps (control periods; "
                                    "= physics steps at sim.physics_rate_hz = controller.rate_hz): "
                                    "each command is applied that late, the drive's PD law on "
                                    "the current state")
    encoder_resolution: float = option(0.0, lo=0.0, hi=0.1,
                                       doc="quantum of the reported joint positions [rad]; 0: "
                                           "exact (the MIT reply's 16 bits still apply)")


@dataclass(frozen=True)
class ForceSensor:
    """The F/T sensor: measured = (1 + scale_error)·true + bias + drift·t (t from the rig's
    start; the rig's tare at start removes what is there then)."""

    bias: tuple[float, ...] = option((0.0,) * 6, lo=-1000.0, hi=1000.0, length=6,
                                     doc="offset of Fx Fy Fz [N] Tx Ty Tz [N·m]")
    scale_error: float = option(0.0, lo=-0.5, hi=0.5, doc="relative gain error")
    drift: tuple[float, ...] = option((0.0,) * 6, lo=-100.0, hi=100.0, length=6,
                                      doc="drift of the six channels [N/s, N·m/s]")


@dataclass(frozen=True)
class Table:
    """The table's plane tilted under the object (the arm's base stays level): gravity's
    component along the plane, m g (sin β cos β, −sin α cos α), pushes the object."""

    tilt: tuple[float, float] = option((0.0, 0.0), lo=-0.1, hi=0.1, length=2,
                                       doc="rotation of the table about x (α) and y (β) of {I} "
                                           "[rad]")


@dataclass(frozen=True)
class Reality:
    """A reality file: its sections (each defaults to no change)."""

    description: str = option("", doc="what this reality stands for")
    floor: Floor = option(default_factory=Floor)
    tool: Tool = option(default_factory=Tool)
    object: ObjectReality = option(default_factory=ObjectReality)
    drives: Drives = option(default_factory=Drives)
    ft: ForceSensor = option(default_factory=ForceSensor)
    table: Table = option(default_factory=Table)
    #: the file it came from and a hash of its bytes (not parsed fields)
    path: str | None = field(default=None, compare=False, init=False)
    sha256: str | None = field(default=None, compare=False, init=False)

    def changes(self, section: str) -> bool:
        """True when ``section`` differs from no change."""
        return getattr(self, section) != getattr(NOMINAL, section)

    @property
    def nominal(self) -> bool:
        return not any(self.changes(f.name) for f in fields(self)
                       if f.name not in ("description", "path", "sha256"))

    def record(self) -> dict:
        """What a run says of the reality it ran under."""
        return {"path": self.path, "sha256": self.sha256, "nominal": self.nominal,
                "description": self.description}


NOMINAL = Reality()


def of_model(task_cfg) -> Reality | None:
    """The planner's own model as a world, for the physics check inside planning: the task's
    kinetic friction (block.mu_k, a calibration's) and drive model (task.drive), which the
    pybullet world does not have by itself; None when they are the thesis's (one μ, ideal
    drives) — the world as it always was.  Not a reality of the lab: a check of the plan
    against what the plan assumes."""
    from planners.objects.block import SLIDE_V_EPS     # the planner's μ(v) scale (casadi)
    block, drive = getattr(task_cfg, "block", None), getattr(task_cfg, "drive", None)
    mu_k = getattr(block, "mu_k", None)
    floor = Floor() if mu_k is None or block.mu_s <= 0 or mu_k >= block.mu_s else \
        dataclasses.replace(Floor(), mu_k_ratio=mu_k / block.mu_s, stribeck_speed=SLIDE_V_EPS)
    drives = Drives()
    if drive is not None and (drive.joint_coulomb or drive.joint_viscous or drive.torque_scale):
        drives = Drives(coulomb=tuple(drive.joint_coulomb), viscous=tuple(drive.joint_viscous),
                        torque_error=tuple(s - 1.0 for s in drive.torque_scale))
    if floor == Floor() and drives == Drives():
        return None
    return dataclasses.replace(NOMINAL, description="the planner's model (calibration)",
                               floor=floor, drives=drives)
MAX_REALITY_BYTES = 64 * 1024


def resolve(path: str | Path) -> Path:
    """A reality path as a protocol gives it (relative: to the repository; `--reality` makes
    the command's path absolute)."""
    p = Path(path)
    return p if p.is_absolute() else REPO / p


def load(path: str | Path, relative_to_repo: bool = False) -> Reality:
    """The reality file at ``path``, every field checked (ConfigError naming file and field)."""
    p = resolve(path) if relative_to_repo else Path(path)
    data = load_yaml(p, "reality")
    if not isinstance(data, dict):
        raise ConfigError(str(p), "<top>", "a reality is a mapping with sections "
                          + ", ".join(f.name for f in fields(Reality) if f.init))
    out = parse(Reality, data, str(p))
    object.__setattr__(out, "path", str(p.resolve()))
    object.__setattr__(out, "sha256", hashlib.sha256(p.read_bytes()).hexdigest())
    return out


def per_joint(values: tuple[float, ...], n: int, default: float = 0.0) -> tuple[float, ...]:
    """A per-joint list as n values (empty: ``default``; one: for all)."""
    if not values:
        return (default,) * n
    return tuple(values) * n if len(values) == 1 else tuple(values)


def check_joints(reality: Reality, n: int, source: str) -> None:
    """The drives' per-joint lists fit ``n`` actuated joints."""
    for name in ("coulomb", "viscous", "torque_error"):
        values = getattr(reality.drives, name)
        if len(values) not in (0, 1, n):
            raise ConfigError(source, f"drives.{name}", f"{len(values)} values: allowed one per "
                              f"actuated joint ({n}), one for all, or none")


def with_override(proto, override: str | None):
    """``proto`` with a command's ``--reality`` (relative to the working folder) as its
    ``sim.reality`` (made absolute), the file checked (ConfigError: exit 2)."""
    from dataclasses import replace
    if override is not None:
        proto = replace(proto, sim=replace(proto.sim, reality=str(Path(override).resolve())))
    of_protocol(proto)
    return proto


def of_protocol(proto) -> Reality:
    """The reality a protocol's simulated world plays: its ``sim.reality`` (relative to the
    repository), else :data:`NOMINAL`; checked against the protocol's joints."""
    if proto.sim.reality is None:
        return NOMINAL
    reality = load(proto.sim.reality, relative_to_repo=True)
    if proto.robot is not None:
        check_joints(reality, len(proto.robot.actuated_joints), reality.path or "<reality>")
    return reality


def drives_plant(plant, reality: Reality):
    """``plant`` behind the reality's drives (drivers.real_drives.RealDrives), or ``plant``
    itself when the drives are as planned."""
    if not reality.changes("drives"):
        return plant
    from drivers.real_drives import RealDrives
    d = reality.drives
    # (the latency is the command path's: command_latency, in the drives' law, not here)
    return RealDrives(plant, coulomb=d.coulomb, viscous=d.viscous, torque_error=d.torque_error,
                      encoder_resolution=d.encoder_resolution)


def command_latency(reality: Reality | None) -> int:
    """Control periods from a command's arrival to the drive applying it (the drives' law acts
    on the current state meanwhile: drivers.emulators.DriveEmulator.set_latency)."""
    return 0 if reality is None else int(reality.drives.latency_steps)


def measured_wrench(wrench, reality: Reality, t_s: float):
    """What the reality's F/T sensor reads for the true ``wrench`` (6 values) at ``t_s`` [s]
    since the rig started: (1 + scale_error)·wrench + bias + drift·t."""
    import numpy as np
    if not reality.changes("ft"):
        return wrench
    f = reality.ft
    return ((1.0 + f.scale_error) * np.asarray(wrench, float) + np.asarray(f.bias)
            + np.asarray(f.drift) * float(t_s))
