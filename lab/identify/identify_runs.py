"""`lab identify`'s work on run folders: read them (:mod:`lab.identify.recorded`), take the
estimators' inputs (:mod:`lab.identify.extract`), run :mod:`calibration.identify` and gather
the result (:class:`Identification`).

Which data feed which estimate: the command latency from every recording's references and
replies; joint friction and torque scale from the time-scaling ladder (free space, the block
removed), else from the repetitions outside their contacts; μ_k, μ_s, ε and the impulse ratio
from the repetitions — on the simulated rig from ``/block/pose``, on the hardware (no pose
stream: the operator measures the final position) μ_k only, from the final displacement and the
plan's post-contact speed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from calibration import identify as est
from calibration.identify_fits import Estimate, NotIdentified, mean_interval
from lab.identify import extract
from lab.identify.recorded import RecordedRun, read_run

#: estimates that decide where the object ends; with none of them identified there is too
#: little data (exit 1)
OBJECT = ("mu_k", "mu_s", "eps_n", "impulse_ratio")


@dataclass
class Identification:
    runs: list[RecordedRun]
    estimates: list[Estimate] = field(default_factory=list)
    missing: list[NotIdentified] = field(default_factory=list)
    joint_names: tuple[str, ...] = ()
    protocol: str = ""
    rig: str = "sim"
    started_from: dict = field(default_factory=dict)    # the calibration the runs used
    started_from_path: str = ""
    notes: list[str] = field(default_factory=list)

    def add(self, r) -> None:
        (self.estimates if isinstance(r, Estimate) else self.missing).append(r)

    def get(self, name: str) -> Estimate | None:
        return next((e for e in self.estimates if e.name == name), None)

    @property
    def identified_any(self) -> bool:
        return bool(self.estimates)

    def document(self, calibration_written: str | None, figures: list[str]) -> dict:
        def num(x):
            return None if x is None or not math.isfinite(x) else float(x)
        return {
            "parameters": {e.name: {"value": num(e.value), "ci95": [num(e.ci95[0]),
                                                                   num(e.ci95[1])],
                                    "unit": e.unit} for e in self.estimates},
            "not_identified": {m.name: m.why for m in self.missing},
            "residual_rms": {e.name: num(e.residual_rms) for e in self.estimates},
            "runs": [str(r.path) for r in self.runs],
            "calibration_written": calibration_written,
            "figures": figures,
            "rig": self.rig,
            "notes": self.notes,
        }


def _protocol_and_model(run: RecordedRun, ident: Identification):
    from lab.planning import preflight
    from lab.protocol.protocol import from_mapping
    from planners.schema import ConfigError
    f = next((f for f in run.files if f.protocol_doc), None)
    if f is None:
        ident.notes.append(f"{run.path}: no protocol attachment: no robot model")
        return None, None
    try:
        proto = from_mapping(f.protocol_doc, f"{f.path}: protocol.yaml")
        return proto, (preflight.robot_model(proto) if proto.robot is not None else None)
    except (ConfigError, ValueError) as exc:
        ident.notes.append(f"no robot model from {f.path.name}'s protocol: {exc}")
        return None, None


def _started_from(run: RecordedRun, ident: Identification) -> None:
    p = run.path / "calibration.yaml"
    if p.is_file() and p.stat().st_size < (1 << 20):
        try:
            doc = yaml.safe_load(p.read_text())
        except (yaml.YAMLError, UnicodeDecodeError):
            doc = None
        if isinstance(doc, dict):
            ident.started_from, ident.started_from_path = doc, str(p)


def _pool(name: str, parts: list, unit: str) -> Estimate | NotIdentified:
    good = [p for p in parts if isinstance(p, Estimate)]
    if not good:
        return parts[0] if parts else NotIdentified(name, "no repetition to look at")
    if len(good) == 1:
        return good[0]
    vals = [g.value for g in good]
    m, ci = mean_interval(vals)
    res = np.asarray(vals) - m
    return Estimate(name, m, ci, unit, float(np.sqrt(np.mean(res ** 2))),
                    np.arange(1, len(vals) + 1, dtype=float), res, unit, len(vals),
                    f"mean of {len(vals)} repetitions ({good[0].method})")


def identify(run_dirs: list[str | Path]) -> Identification:
    runs = [read_run(d) for d in run_dirs]          # ConfigError before anything is written
    ident = Identification(runs=runs, rig=runs[0].rig)
    proto, model = _protocol_and_model(runs[0], ident)
    ident.protocol = proto.name if proto is not None else runs[0].path.name
    _started_from(runs[0], ident)
    files = [f for r in runs for f in r.files]
    ident.joint_names = files[0].joint_names
    period = (1.0 / proto.controller.rate_hz if proto is not None else
              float(np.median(np.diff(files[0].t_js))) if len(files[0].t_js) > 1 else 1e-3)

    # the object: contacts and slides of the repetitions
    reps = [rd for f in (f for r in runs for f in r.executes)
            if (rd := extract.repetition(f, model)) is not None]
    windows = {Path(f.path): [(c.t0, c.t1) for c in rd.contacts]
               for r in runs for f in r.executes for rd in reps if rd.label == f.path.name}
    contacts = [c for rd in reps for c in rd.contacts]
    if ident.rig == "hardware":
        ident.add(_mu_k_hardware(runs))
        for name in ("mu_s", "eps_n"):
            ident.add(NotIdentified(name, "the real rig records no block pose (the operator "
                                    "measures only the final position): needs /block/pose"))
    else:
        ident.add(est.mu_k_from_slides([s for rd in reps for s in rd.slides]) if reps else
                  NotIdentified("mu_k", "no execute repetition with F/T data"))
        mass = _mass(files)
        ident.add(_pool("mu_s", [est.mu_s_from_breakaway(rd.t_force, rd.force_n, rd.t_pose,
                                                         rd.s_pose, mass, label=rd.label)
                                 for rd in reps if len(rd.t_pose) > 1], "1")
                  if mass else NotIdentified("mu_s", "no block mass in the plan"))
        ident.add(est.restitution([c.tool_before for c in contacts],
                                  [c.tool_after for c in contacts],
                                  [c.obj_before for c in contacts],
                                  [c.obj_after for c in contacts]))
    ident.add(est.impulse_ratio([c.impulse_Ns for c in contacts],
                                [c.impulse_plan_Ns for c in contacts]))

    # the arm: latency, then friction with the torque placed where the latency fit puts it
    tau_max = model.tau_max if model is not None else None
    lat, d_state = est.latency(extract.commands(files, tau_max), period)
    ident.add(lat)
    if model is None:
        ident.add(NotIdentified("joint_friction", "no robot model (protocol attachment "
                                "missing or unusable): no inverse dynamics"))
        return ident
    free = [f for r in runs for f in r.ladder]
    source = "time-scaling ladder (free space)"
    if not free:
        free = [f for r in runs for f in r.executes]
        source = "repetitions outside their contacts (no time-scaling ladder recorded)"
    samples = extract.joint_samples(free, model, d_state, period, windows)
    if samples is None:
        ident.add(NotIdentified("joint_friction", "no free joint motion recorded (no "
                                "time-scaling ladder, no repetition with joint states)"))
    else:
        found, missing = est.joint_friction(samples.tau_model, samples.tau, samples.v,
                                            ident.joint_names, samples.t, samples.groups,
                                            samples.sign)
        for e in found:
            e.method += f", {source}"
        for x in found + missing:
            ident.add(x)
    return ident


def _mass(files) -> float | None:
    for f in files:
        if f.plan is not None and (f.plan.task.get("block") or {}).get("mass"):
            return float(f.plan.task["block"]["mass"])
    return None


def _mu_k_hardware(runs: list[RecordedRun]) -> Estimate | NotIdentified:
    """μ_k from v² = 2 μ_k g d: v the plan's block speed after its last contact, d the slide
    from the plan's block position there to the measured final position (along the push)."""
    v_after, dist = [], []
    for r in runs:
        finals = {int(x.get("repetition", -1)): x.get("final_position")
                  for x in (r.summary or {}).get("repetitions", []) if isinstance(x, dict)}
        for f in r.executes:
            plan = f.plan
            final = (f.outcome or {}).get("final_position") or finals.get(f.repetition or -1)
            if plan is None or not final or not plan.contact_stages:
                continue
            n = extract.normal_of(plan)[:2]
            k = min(plan.contact_stages[-1] + 1, plan.N - 1)
            v_after.append(float(plan.v_obj[k, :2] @ n))
            dist.append(float((np.asarray(final[:2], float) - plan.q_obj[k, :2]) @ n))
    r = est.mu_k_from_displacement(v_after, dist)
    if isinstance(r, NotIdentified):
        r.why += (" (the real rig has no /block/pose: μ_k from the slide needs the pose "
                  "stream; from the final displacement it needs the measured final positions)")
    return r
