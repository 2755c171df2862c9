"""A new calibration version from an identification: ``data/calibration/identified/
<protocol>-<UTC timestamp>.yaml`` (a new name every time, never an existing file), holding the
identified values under the planner's field names — ``block_mass``, ``mu_s`` as in
``data/calibration/friction.yaml``, and ``mu_k``, ``eps_n``, ``joint_coulomb``,
``joint_viscous``, ``torque_scale`` (per joint, in the model's joint order), ``latency_s`` —
and the provenance (runs, date, raw values, intervals, residuals, the calibration it started
from) as the file's leading comment, so that the calibration parser reads the values alone.
Values are written within their physical range (:data:`RANGES`); an identified μ_k above the
μ_s written raises μ_s to it (the planner's calibration requires μ_k ≤ μ_s).

A value not identified is taken from the calibration the runs started from; a per-joint field
is written only when every joint's value was identified (the others keep the started-from
calibration's, if it has them)."""
from __future__ import annotations

import os
from datetime import datetime, timezone
from pathlib import Path

import yaml

from lab.identify.identify_runs import Identification
from planners.constants import REPO

DEFAULT_DIR = REPO / "data" / "calibration" / "identified"
SCALARS = ("mu_s", "mu_k", "eps_n", "latency_s")
PER_JOINT = ("joint_coulomb", "joint_viscous", "torque_scale")
#: the fields of today's friction calibration, kept as the started-from file has them
KEPT = ("block_mass", "mu_s", "mu_s_std", "readings_N", "date", "source", "operator_note")
#: the physical range each field is written within (an estimate of a zero friction or latency
#: comes out a little negative as often as positive; the raw value is in the provenance)
RANGES = {"mu_s": (0.0, 5.0), "mu_k": (0.0, 5.0), "eps_n": (0.0, 1.0), "latency_s": (0.0, 1.0),
          "joint_coulomb": (0.0, 1e3), "joint_viscous": (0.0, 1e3), "torque_scale": (0.0, 10.0)}


def _clip(field: str, x: float) -> float:
    lo, hi = RANGES[field]
    return round(min(max(float(x), lo), hi), 9)


def values(ident: Identification, when: datetime) -> dict:
    base = dict(ident.started_from)
    doc = {k: base[k] for k in KEPT if k in base}
    for k in PER_JOINT + SCALARS:
        if k in base and k not in doc:
            doc[k] = base[k]
    for name in SCALARS:
        e = ident.get(name)
        if e is not None:
            doc[name] = _clip(name, e.value)
    if ident.get("mu_s") is not None:
        doc["mu_s_std"] = None          # (an interval, not pulls: see the provenance)
        doc["readings_N"] = []
    for field in PER_JOINT:
        es = [ident.get(f"{field}.{j}") for j in ident.joint_names]
        if es and all(e is not None for e in es):
            doc[field] = [_clip(field, e.value) for e in es]
    if "mu_k" in doc and "mu_s" in doc and doc["mu_k"] > doc["mu_s"]:
        # a slide slower than the static μ allows: the block breaks away at least at μ_k
        # (μ_s was not identified here, or identified lower within its noise)
        doc["mu_s"] = doc["mu_k"]
    doc["date"] = when.strftime("%Y-%m-%dT%H:%M:%SZ")
    doc["operator_note"] = (f"identified by `lab identify` from {len(ident.runs)} run "
                            f"folder(s) of {ident.protocol}; provenance in the comment above")
    return doc


def provenance(ident: Identification, when: datetime) -> str:
    lines = [f"Identified by `lab identify` on {when.strftime('%Y-%m-%dT%H:%M:%SZ')} "
             f"({ident.rig} rig, protocol {ident.protocol})",
             f"started from: {ident.started_from_path or '(no calibration in the run folder)'}",
             "runs:"] + [f"  {r.path}" for r in ident.runs] + \
        ["fits (value, 95 % interval, residual rms):"]
    for e in ident.estimates:
        lines.append(f"  {e.name}: {e.value:.6g} [{e.ci95[0]:.6g}, {e.ci95[1]:.6g}] {e.unit}; "
                     f"rms {e.residual_rms:.3g} {e.residual_unit} (n = {e.n}; {e.method})")
    if ident.missing:
        lines.append("not identified (kept from the started-from calibration):")
        lines += [f"  {m.name}: {m.why}" for m in ident.missing]
    return "".join(f"# {ln}\n" for ln in lines)


def write(ident: Identification, out_dir: str | Path | None = None,
          when: datetime | None = None) -> Path:
    """Write a new version; the name carries the UTC time to the microsecond and, should it
    exist all the same, a counter (the file is created exclusively: nothing is overwritten)."""
    when = when or datetime.now(timezone.utc)
    d = Path(out_dir) if out_dir is not None else DEFAULT_DIR
    d.mkdir(parents=True, exist_ok=True)
    stem = f"{ident.protocol}-{when.strftime('%Y%m%dT%H%M%S%fZ')}"
    text = provenance(ident, when) + yaml.safe_dump(values(ident, when), sort_keys=False,
                                                    allow_unicode=True)
    for i in range(1000):
        path = d / (f"{stem}.yaml" if i == 0 else f"{stem}-{i}.yaml")
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        return path
    raise FileExistsError(f"{d}: no free name for {stem}.yaml")
