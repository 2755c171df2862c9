"""The bring-up check an operator runs before a day's experiments (`lab check-rig`, issue 26).

Nothing moves: the drives are only configured and read (the exit-motor-mode query, a no-op for a
drive at rest: zero gains, zero torque), the F/T stream is read, not tared.  The check reports

* per drive: CAN id, bus, position, temperature, error code, reply latency (command sent → reply
  received, median and max over the reads) and how many reads it answered;
* per bus: its drives and the load of the control loop at ``controller.rate_hz``
  (drivers.can_timing, worst-case stuffing) against :data:`drivers.can_timing.MAX_LOAD`;
* the F/T sensor: sample rate, the newest sample's age, the unloaded reading (the bias a tare
  would remove) and the lost datagrams;
* the URDF's joint, velocity and effort limits against what the drives encode (rig.p_range,
  v_range, t_range).

Every line that is not ready says what and why in :attr:`BringUp.problems`; `lab check-rig` exits
1 when there is any.  :func:`check` is rig-agnostic: it uses only :class:`lab.rig.rig.Rig`.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from drivers.can_timing import MAX_LOAD, bus_load

#: reads of every drive (the replies' latency statistics come from these)
READS = 50
#: a drive answering fewer of the reads is not ready (a stray late reply on a loaded host is
#: not a dead drive; the counts are in the report either way)
MIN_ANSWERED = 0.9


@dataclass
class DriveReport:
    name: str
    can_id: int
    bus: str
    position_rad: float | None
    temperature_c: float | None
    error_code: int | None
    latency_ms: dict                 # {p50, max} over the answered reads; {} if none
    answered: int                    # of the reads
    reads: int
    range_rad: list                  # the joint's range [lo, hi] (URDF unless narrowed)


@dataclass
class BusReport:
    channel: str
    bitrate: float
    drives: list
    load: float                      # of the wire at the control rate, worst-case stuffing
    max_load: float = MAX_LOAD


@dataclass
class LimitReport:
    joint: str
    quantity: str                    # position, velocity, effort
    urdf: float                      # the largest magnitude the robot model allows
    drive: float                     # what the drives encode (± rig.*_range)
    unit: str

    @property
    def ok(self) -> bool:
        return self.urdf <= self.drive


@dataclass
class BringUp:
    rig: str
    rate_hz: float
    drives: list = field(default_factory=list)
    buses: list = field(default_factory=list)
    ft: dict = field(default_factory=dict)
    limits: list = field(default_factory=list)
    problems: list = field(default_factory=list)

    @property
    def ready(self) -> bool:
        return not self.problems

    def document(self) -> dict:
        return {"ready": self.ready, "rig": self.rig, "rate_hz": self.rate_hz,
                "drives": [asdict(d) for d in self.drives],
                "buses": {b.channel: asdict(b) for b in self.buses},
                "ft": self.ft,
                "limits": [{**asdict(x), "ok": x.ok} for x in self.limits],
                "problems": list(self.problems)}


def limits(proto, model) -> list[LimitReport]:
    """The robot model's limits against the drives' MIT ranges, joint by joint."""
    rig = proto.rig
    out = []
    for j, name in enumerate(model.joint_names):
        top_q = max(abs(float(model.q_lower[j])), abs(float(model.q_upper[j])))
        out += [LimitReport(name, "position", top_q, rig.p_range, "rad"),
                LimitReport(name, "velocity", float(model.v_max[j]), rig.v_range, "rad/s"),
                LimitReport(name, "effort", float(model.tau_max[j]), rig.t_range, "N·m")]
    return out


def bus_reports(groups, rate_hz: float) -> list[BusReport]:
    """Each bus's load at the control rate (8-byte commands, the group's reply length), as
    the protocol check computes it."""
    return [BusReport(g.channel, float(g.bitrate), list(g.drives),
                      bus_load(len(g.drives), rate_hz, g.bitrate, 8, g.reply_bytes, "worst"))
            for g in groups]


def check(rig, proto, model, groups, reads: int = READS) -> BringUp:
    """Configure the drives and the F/T stream of an opened ``rig`` and read them ``reads``
    times (nothing is armed or tared); the report.  ``groups``: the protocol's bus groups."""
    out = BringUp(rig.kind, proto.controller.rate_hz)
    out.limits = limits(proto, model)
    for x in out.limits:
        if not x.ok:
            out.problems.append(f"{x.joint}: the robot's {x.quantity} limit {x.urdf:g} {x.unit} "
                                f"is beyond what the drives encode (±{x.drive:g} {x.unit})")
    out.buses = bus_reports(groups, out.rate_hz)
    for b in out.buses:
        if b.load > b.max_load:
            out.problems.append(f"bus {b.channel}: load {b.load:.0%} at {out.rate_hz:g} Hz "
                                f"exceeds {b.max_load:.0%}")
    bus_of = {name: g.channel for g in groups for name in g.drives}
    ids = dict(zip(model.joint_names, proto.rig.drive_ids))
    rig.start_reading()
    latency: dict[str, list[float]] = {n: [] for n in model.joint_names}
    last = None
    for _ in range(reads):
        last = rig.idle_read()
        for s in last.states:
            if s.fresh:
                latency[s.name].append((s.t_ns - last.t_ns) / 1e6)
    for j, name in enumerate(model.joint_names):
        s = last.states[j] if last is not None else None
        lat = np.asarray(latency[name])
        rep = DriveReport(
            name, int(ids[name]), bus_of.get(name, "?"),
            None if s is None or not np.isfinite(s.position) else float(s.position),
            None if s is None else s.temperature_c, None if s is None else s.error_code,
            {"p50": float(np.median(lat)), "max": float(lat.max())} if lat.size else {},
            int(lat.size), reads, [float(model.q_lower[j]), float(model.q_upper[j])])
        out.drives.append(rep)
        out.problems += _drive_problems(rep, proto.rig.max_temperature_c)
    out.ft = _ft_report(rig, proto.rig.ft_max_age_s)
    if out.ft["problem"]:
        out.problems.append(out.ft["problem"])
    return out


def _drive_problems(d: DriveReport, max_temperature_c: float) -> list[str]:
    who = f"{d.name} (id {d.can_id}, bus {d.bus})"
    if d.answered == 0:
        return [f"{who}: no reply to {d.reads} reads (power, wiring, id, bitrate?)"]
    out = []
    if d.answered < MIN_ANSWERED * d.reads:
        out.append(f"{who}: answered {d.answered} of {d.reads} reads (fewer than "
                   f"{MIN_ANSWERED:.0%}: wiring, bitrate, bus load, or a host that cannot keep "
                   "the rate)")
    if d.error_code:
        out.append(f"{who}: reports error code {d.error_code}")
    if d.temperature_c is not None and d.temperature_c > max_temperature_c:
        out.append(f"{who}: {d.temperature_c:.1f} °C above rig.max_temperature_c "
                   f"{max_temperature_c:g} °C")
    lo, hi = d.range_rad
    if d.position_rad is not None and not lo <= d.position_rad <= hi:
        out.append(f"{who}: position {d.position_rad:.4f} rad outside its range "
                   f"{lo:.4g} … {hi:.4g} rad (zero offset? the arm must not be armed)")
    return out


def _ft_report(rig, max_age_s: float) -> dict:
    samples = rig.ft.read_samples()
    age = rig.ft.age_s()
    stats = rig.ft.stats
    rep = {"samples": len(samples), "rate_hz": None, "age_s": age, "bias": None,
           "lost": int(stats.lost), "status_errors": int(stats.status_errors), "problem": ""}
    if len(samples) >= 2:
        span = (samples[-1].t_ns - samples[0].t_ns) / 1e9
        rep["rate_hz"] = (len(samples) - 1) / span if span > 0 else None
        w = np.array([s.wrench for s in samples], float)
        rep["bias"] = {"force_N": w[:, :3].mean(axis=0).tolist(),
                       "torque_Nm": w[:, 3:].mean(axis=0).tolist()}
    if not samples:
        rep["problem"] = "F/T sensor: no sample received (address, cable, streaming?)"
    elif age is not None and age > max_age_s:
        rep["problem"] = (f"F/T sensor: newest sample {age:.3f} s old (rig.ft_max_age_s "
                          f"{max_age_s:g} s)")
    return rep
