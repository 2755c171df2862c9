"""Protocol sections ``controller``, ``sim`` and ``rig``: configuration only.

Plain dataclasses on planners.schema, importing no hardware, physics or solver library, so
that validating a protocol stays light; lab.control.controller, lab.sim.sim and lab.rig.rig
re-export them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planners.schema import option

#: rig.kind: lab.rig.kinds.open_rig builds each
RIG_KINDS = ("sim", "emulated", "hardware")

GAZEBO_KP = (20.0, 50.0, 50.0, 50.0, 50.0)
GAZEBO_KD = (10.0, 15.0, 15.0, 1.0, 1.0)


@dataclass(frozen=True)
class ControllerConfig:
    """Protocol section ``controller``: per-joint gains and the loop rate."""

    kp: tuple[float, ...] = option(GAZEBO_KP, lo=0.0, hi=1e5, doc="position gains [N·m/rad]")
    kd: tuple[float, ...] = option(GAZEBO_KD, lo=0.0, hi=1e4, doc="velocity gains [N·m·s/rad]")
    ki: tuple[float, ...] = option((), lo=0.0, hi=1e5,
                                   doc="integral gains [N·m/(rad·s)], small if any; "
                                       "empty = no integral term")
    integral_limit: float = option(5.0, lo=0.0, hi=1e4,
                                   doc="anti-windup bound on |k_i ∫e dt| per joint [N·m]")
    rate_hz: float = option(1000.0, lo=1.0, hi=1e5, doc="control rate [Hz]")
    timing: str = option("integrator", choices=("integrator", "stage"),
                         doc="integrator: q̇_opt and τ_opt read h_s/2 ahead, where the plan's "
                             "semi-implicit Euler puts them (module doc); stage: (4.14)–(4.15) "
                             "at the stage times")

    def validate(self):
        if len(self.kd) != len(self.kp):
            return "kd", f"needs one gain per joint, as kp ({len(self.kp)}), got {len(self.kd)}"
        if self.ki and len(self.ki) != len(self.kp):
            return "ki", f"needs one gain per joint, as kp ({len(self.kp)}), got {len(self.ki)}"
        return None

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class Randomization:
    """Spreads for repetitions (all 0: the nominal experiment).  Physical parameters are drawn
    uniformly in ±spread (bounded, so μ and m stay physical); the force-sensor noise is a
    Gaussian standard deviation per sample."""

    mu_s: float = option(0.0, lo=0.0, hi=1.0, doc="± block–table friction coefficient")
    mass: float = option(0.0, lo=0.0, hi=10.0, doc="± block mass [kg]")
    placement: float = option(0.0, lo=0.0, hi=0.5, doc="± offset of the block centre, x and y [m]")
    yaw: float = option(0.0, lo=0.0, hi=math.pi, doc="± block yaw [rad]")
    force_noise: float = option(0.0, lo=0.0, hi=1000.0,
                                doc="σ of the measured normal force's noise [N]")

    def sample(self, rng: np.random.Generator, mu_s: float, mass: float) -> "Perturbation":
        """One draw around the nominal μ and m (always five uniforms, so that a seed gives the
        same placement whatever the spreads)."""
        u = rng.uniform(-1.0, 1.0, size=5)
        return Perturbation(mu_s=max(0.0, mu_s + self.mu_s * u[0]),
                            mass=max(0.05 * mass, mass + self.mass * u[1]),
                            offset=(self.placement * u[2], self.placement * u[3]),
                            yaw_offset=self.yaw * u[4], force_noise=self.force_noise)


@dataclass(frozen=True)
class Perturbation:
    """The values one repetition ran with."""

    mu_s: float
    mass: float
    offset: tuple[float, float]
    yaw_offset: float
    force_noise: float


@dataclass(frozen=True)
class SimConfig:
    """Protocol section ``sim``: the simulated world and when a run is over."""

    physics_rate_hz: float = option(1000.0, lo=10.0, hi=1e6, doc="pybullet step rate [Hz]")
    block_model: str = option("free", choices=("free", "planar"),
                              doc="free: a rigid box on the table (it can tip); planar: the "
                                  "planner's 3-DOF block (6.1) with Coulomb friction μ m g")
    mu_s: float | None = option(None, lo=0.0, hi=2.0,
                                doc="block–table friction override (default task.block.mu_s)")

    def block_mu(self, task_mu: float) -> float:
        """The simulated block–table μ_s: the override if set (0 included), else the task's."""
        return task_mu if self.mu_s is None else self.mu_s
    tool_friction: float = option(0.0, lo=0.0, hi=2.0,
                                  doc="tool–block friction; 0 = frictionless as in the plan")
    solver_iterations: int = option(50, lo=1, hi=10000, doc="pybullet constraint iterations")
    rest_speed: float = option(1e-3, lo=0.0, hi=1.0, doc="block 'at rest' below this [m/s]")
    rest_time: float = option(0.1, lo=0.0, hi=10.0, doc="... for this long [s]")
    max_settle_s: float = option(3.0, lo=0.0, hi=60.0,
                                 doc="cap on the time simulated past the horizon [s]")
    upright_tilt: float = option(0.1, lo=0.0, hi=math.pi,
                                 doc="the block counts as upright below this tilt [rad]")
    randomization: Randomization = option(default_factory=Randomization)
    reality: str | None = option(None, doc="reality file the simulated world plays instead of "
                                           "the planner's model (lab.sim.reality; relative to "
                                           "the repository; `--reality` overrides); default "
                                           "none: the planner's parameters")


#: classic CAN bit rates [bit/s]: ISO 11898 runs to 1 Mbit/s, few transceivers below 10 kbit/s
CAN_BITRATE_RANGE = (10_000.0, 1_000_000.0)
#: the default split (``rig.buses`` not given): the actuated joints in order over these channels
DEFAULT_CHANNELS = ("can0", "can1")


@dataclass(frozen=True)
class BusGroupConfig:
    """One CAN channel of the rig (``rig.buses[i]``) and the drives on it."""

    channel: str = option(doc="the CAN channel (SocketCAN: can0, …; slcan: the serial port)")
    drives: tuple[str, ...] = option(doc="the actuated joints whose drives are on this channel, "
                                         "by name (robot.actuated_joints)")
    bitrate: float = option(1_000_000.0, lo=CAN_BITRATE_RANGE[0], hi=CAN_BITRATE_RANGE[1],
                            doc="the channel's bit rate, classic CAN [bit/s]")
    reply_bytes: int = option(6, lo=6, hi=8, doc="the drives' reply length: 6 (position, "
                                                 "velocity, torque) or 8 (+ temperature, error "
                                                 "code); sets the bus load and what is a reply")

    def validate(self):
        if not self.channel or not self.channel.isprintable() or len(self.channel) > 256:
            return "channel", f"{self.channel[:40]!r}: expected a channel name (e.g. can0)"
        if not self.drives:
            return "drives", "an empty bus: name at least one actuated joint, or drop the bus"
        if self.reply_bytes not in (6, 8):
            return "reply_bytes", f"{self.reply_bytes}: MIT drives reply with 6 or 8 bytes"
        twice = sorted({d for d in self.drives if self.drives.count(d) > 1})
        if twice:
            return "drives", f"joint {twice[0]!r} is listed twice"
        return None


def bus_groups(rig: "RigConfig", joint_names) -> tuple[BusGroupConfig, ...]:
    """The rig's CAN channels with their drives: ``rig.buses`` as written, or (not given) the
    default split — the first ⌈n/2⌉ of the n actuated joints on can0, the rest on can1, at
    1 Mbit/s (one channel when n = 1).  No checks here: lab.protocol.protocol.check_sections
    refuses a split that misses a joint or overloads a bus."""
    if rig.buses:
        return rig.buses
    names = tuple(joint_names)
    half = -(-len(names) // 2)
    parts = (names[:half], names[half:])
    return tuple(BusGroupConfig(channel=ch, drives=part)
                 for ch, part in zip(DEFAULT_CHANNELS, parts) if part)


@dataclass(frozen=True)
class RigConfig:
    """Protocol section ``rig``."""

    kind: str = option("sim", choices=RIG_KINDS,
                       doc="sim: lock-step pybullet; emulated: the pybullet world behind slcan "
                           "adapters and a Net F/T in another process, in wall-clock time "
                           "(lab.rig.emulated); hardware: the arm")
    # drives (both kinds): MIT-mode ranges of the drive model, one CAN id per actuated joint
    drive_ids: tuple[int, ...] = option((1, 2, 3, 4, 5), lo=1, hi=127,
                                        doc="standard (11-bit) CAN ids; the drives' replies "
                                            "carry the id in one byte and 0 is the host")
    # each must cover the robot's limits (lab.planning.preflight: the rig refuses to start)
    p_range: float = option(12.5, lo=0.1, hi=1000.0,
                            doc="MIT position range ± [rad]; covers every joint's position range")
    v_range: float = option(30.0, lo=0.1, hi=1000.0,
                            doc="MIT velocity range ± [rad/s]; covers every velocity limit")
    t_range: float = option(40.0, lo=0.1, hi=1000.0,
                            doc="MIT torque range ± [N·m]; covers every torque limit")
    kp_max: float = option(500.0, lo=1.0, hi=1e5)
    kd_max: float = option(20.0, lo=0.1, hi=1e4)
    watchdog_cycles: int = option(5, lo=1, hi=1000)
    damping_kd: float = option(2.0, lo=0.0, hi=100.0, doc="Kd of the safe (damping) state")
    max_temperature_c: float = option(80.0, lo=0.0, hi=200.0,
                                      doc="a drive reporting more (8-byte replies) faults the bus")
    buses: tuple[BusGroupConfig, ...] = option(
        (), doc="the CAN channels and the drives on each (e.g. can0 with J1, J2, J3 and can1 "
                "with J4, J5; protocols/exp2.yaml): every actuated joint on exactly "
                "one channel, each channel's bus load at controller.rate_hz (worst-case bit "
                "stuffing) at most 80 % (drivers.can_timing.MAX_LOAD); not given: the "
                "actuated joints in order, the first ⌈n/2⌉ on can0 and the rest on can1, at "
                "1 Mbit/s")
    # hardware only
    can_interface: str = option("socketcan", doc="python-can interface of every channel")
    ft_address: str = option("192.168.1.1", doc="ATI Net F/T address")
    # the Net F/T sends int32 counts: beyond 2³¹ counts per unit, 1 N (1 N·m) is out of range
    ft_counts_per_force: float = option(1e6, lo=1.0, hi=2.0**31,
                                        doc="the sensor's counts per N (its calibration)")
    ft_counts_per_torque: float = option(1e6, lo=1.0, hi=2.0**31,
                                         doc="the sensor's counts per N·m")
    ft_max_age_s: float = option(0.1, lo=0.001, hi=10.0,
                                 doc="fault (safe state) when the newest F/T sample is older [s]")
    # emulated only (lab.rig.emulated)
    realtime_priority: int = option(10, lo=0, hi=99,
                                    doc="SCHED_FIFO priority of the emulated rig's host loop "
                                        "and emulator process (Linux; where refused, normal "
                                        "scheduling); 0: normal scheduling")
    # (simulation settings — physics rate, block model, sensor noise, repetition spreads — are
    #  the protocol's `sim` section, SimConfig above; the loop rate is controller.rate_hz)

    def validate(self):
        if self.damping_kd > self.kd_max:
            return "damping_kd", f"{self.damping_kd} exceeds the drives' kd_max ({self.kd_max})"
        return None


@dataclass(frozen=True)
class MpcConfig:
    """Protocol section ``mpc``: the closed loop of Algorithm 5.1 (§5.4) against the simulated
    world (`lab mpc`, lab.mpc.mpc)."""

    mode: str = option("nmpc_pd", choices=("nmpc", "nmpc_pd", "open_loop_pd"),
                       doc="nmpc: NMPC torques only; nmpc_pd: NMPC + PD (kp, kd); "
                           "open_loop_pd: the offline plan + PD (open_loop_kp/kd), no re-solves")
    rate_hz: float | None = option(None, lo=1.0, hi=1000.0,
                                   doc="NMPC sampling rate [Hz]; default 1/h (one stage)")
    horizon_stages: int | None = option(None, lo=3, hi=400,
                                        doc="stages of the online problem; default the task's N "
                                            "(shorter: its final arm state is pinned to the plan, "
                                            "its object target is the plan re-aimed from the "
                                            "measured start)")
    shrinking: bool = option(False, doc="shrinking horizon (end time fixed at T) instead of "
                                        "receding (T constant, the thesis's choice)")
    solver: str = option("ipopt_branch",
                         choices=("ipopt_branch", "ipopt_warm", "sqp_rti", "sqp_rti_gn"),
                         doc="online solve: IPOPT on the contact-mode branch NLP, the relaxed "
                             "MPCC warm-started at the fixed ε, or one SQP step (real-time "
                             "iteration, HPIPM QP) on the branch NLP with the exact or the "
                             "Gauss–Newton Hessian")
    max_iter: int = option(100, lo=1, hi=10000, doc="iteration budget per online solve")
    branch_rounds: int | None = option(None, lo=1, hi=100,
                                       doc="contact-mode rounds of an ipopt_branch solve; "
                                           "default the solver's (SolverSettings."
                                           "branch_rounds); 1: no mode-switch re-solve online")
    accept_constr_viol: float = option(0.0, lo=0.0, hi=1.0,
                                       doc="a solve stopped by its budget (max_iter, "
                                           "branch_rounds) is used when its last iterate "
                                           "violates no constraint or bound by more than this "
                                           "(SI units of each row); 0: never")
    budget_ms: float | None = option(None, lo=0.0, hi=10000.0,
                                     doc="deadline per solve [ms]; default one sampling period; "
                                         "a later answer is discarded (deadline miss)")
    latency: str = option("measured", choices=("measured", "fixed"),
                          doc="when a solve's torque starts to apply: after its measured wall "
                              "time (rounded up to control periods) or after fixed_latency_ms "
                              "(simulated clock: results independent of machine load)")
    fixed_latency_ms: float = option(0.0, lo=0.0, hi=10000.0,
                                     doc="latency of every solve when latency: fixed [ms]")
    kp: float = option(5.0, lo=0.0, hi=1e4, doc="NMPC + PD position gain [N·m/rad] (§5.4)")
    kd: float = option(0.1, lo=0.0, hi=1e3, doc="NMPC + PD velocity gain [N·m·s/rad]")
    open_loop_kp: float = option(20.0, lo=0.0, hi=1e4, doc="open loop + PD position gain")
    open_loop_kd: float = option(1.0, lo=0.0, hi=1e3, doc="open loop + PD velocity gain")
    object_feedback: str = option("start", choices=("start", "none"),
                                  doc="start: the object's rest pose is measured once when the "
                                      "loop starts (none during the push, §5.4); none: never")
    disturbance: str = option("none", choices=("none", "impulse", "displaced", "friction",
                                               "delay"),
                              doc="impulse on the arm before contact, object displaced after "
                                  "planning, μ_s off, sensing delay")
    impulse_Ns: float = option(0.5, lo=0.0, hi=100.0, doc="impulse on the tool [N·s]")
    impulse_at_s: float = option(0.15, lo=0.0, hi=100.0, doc="... starting at [s]")
    impulse_duration_s: float = option(0.01, lo=0.001, hi=1.0, doc="... over [s]")
    displacement_m: float = option(0.02, lo=0.0, hi=1.0,
                                   doc="object displaced by this in a seeded direction [m]")
    mu_error: float = option(0.2, lo=0.0, hi=0.9, doc="μ_s off by ± this fraction (seeded sign)")
    delay_ms: float = option(10.0, lo=0.0, hi=1000.0,
                             doc="sensing delay of the joint states under disturbance delay "
                                 "(what the world does) [ms]")
    sensing_delay_ms: float | None = option(
        None, lo=0.0, hi=1000.0,
        doc="sensing delay the controller assumes and compensates (lab.mpc.mpc.DelayCompensation): "
            "the NMPC starts from the delayed report predicted forward by this much with the "
            "applied torques; default: the delay the loop has (delay_ms under disturbance "
            "delay, else 0) — a known latency is compensated; 0: no compensation [ms]")
    delay_pd: str = option("predicted", choices=("predicted", "delayed"),
                           doc="PD terms under a compensated delay: predicted: the report "
                               "predicted to now against the current reference (Smith "
                               "predictor); delayed: the report against the reference of its "
                               "own time (the feedback acts a delay late)")
    trials: int = option(20, lo=1, hi=10000, doc="seeded trials of `bench`-style comparisons")

    def validate(self):
        if self.shrinking and self.horizon_stages is not None:
            return "shrinking", "a shrinking horizon runs on the task's own stages: drop " \
                                "horizon_stages"
        return None
