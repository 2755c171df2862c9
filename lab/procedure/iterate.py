"""The identify → re-plan loop of issue 25 (`lab run PROTOCOL --iterate K`) and its model-free
baseline, on the same rig and reality.

* model-based: iteration 0 runs the protocol as it is; after iteration i the runs' MCAP files are
  identified (`lab identify`: μ_k, restitution, drive friction and scale, latency) into a new
  calibration version, the next iteration re-plans with it and runs again — K times;
* run-to-run baseline: no model; after each iteration the commanded target is shifted by the mean
  measured error along the push (the displacement asked for changes by −mean error), the
  calibration staying the protocol's — K times, from the same iteration 0.

A run that does not complete (a fault, a failed step, an operator's stop) ends the loop there:
its iteration is kept with its ``status`` and ``message``, and the document says ``stopped``.

Every iteration is a whole `lab run` (its own run folder under the loop's folder, its own report);
the errors here are measured against the target the experimenter asked for (not the shifted one
the baseline commands), so both loops are judged by one yardstick.  ``iterations.json`` in the
loop's folder holds :func:`iterate`'s document; ``iterations.png`` draws Fig 6.18 per iteration.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Callable

import numpy as np

from planners.objects.block import push_normal
from planners.plan import within_target


def requested(proto) -> tuple[np.ndarray, float, np.ndarray]:
    """(target, window, push direction in the table plane) the experimenter asked for."""
    task = proto.task
    return (np.asarray(task.target(), float), float(task.window),
            np.asarray(push_normal(task.block.yaw)[:2], float))


def judged(summary: dict, target, window: float, normal) -> dict:
    """The repetitions of one run judged against ``target`` ± ``window``: ``error_m`` {mean,
    std} of ‖final − target‖, ``inside`` (count), ``repetitions`` (count), ``errors_m`` and the
    signed error along the push ``along_m`` per repetition (negative: short)."""
    finals = np.array([r["final_position"][:2] for r in summary["repetitions"]
                       if r.get("final_position") is not None], float).reshape(-1, 2)
    if finals.size == 0:
        return {"error_m": {"mean": None, "std": None}, "inside": 0, "repetitions": 0,
                "errors_m": [], "along_m": []}
    d = finals - np.asarray(target, float)
    errs = np.linalg.norm(d, axis=1)
    return {"error_m": {"mean": float(errs.mean()),
                        "std": float(errs.std(ddof=1)) if len(errs) > 1 else 0.0},
            "inside": int(sum(within_target(f, target, window) for f in finals)),
            "repetitions": int(len(errs)), "errors_m": errs.tolist(),
            "along_m": (d @ np.asarray(normal, float)).tolist()}


def shifted(proto, along_m: float):
    """The protocol with the displacement asked for changed by −``along_m`` (the run-to-run
    correction: a push that ended ``along_m`` short is asked for that much more)."""
    task = proto.task
    d = max(0.0, float(task.displacement) - float(along_m))
    return dataclasses.replace(proto, task=dataclasses.replace(task, displacement=d))


def calibrated(proto, calibration: str | Path):
    return dataclasses.replace(proto, calibration=str(calibration))


def iterate(proto, k: int, *, run: Callable[[object], dict],
            identify: Callable[[list[Path], Path], tuple[Path | None, dict]],
            baseline: bool = True, log: Callable[[str], None] = print) -> dict:
    """K identify iterations after iteration 0, and (``baseline``) K run-to-run corrections.

    ``run(protocol) -> summary document`` carries out one `lab run` (its summary.json);
    ``identify(run_dirs, calibration) -> (new calibration path or None, identify document)``
    identifies the runs and writes a new calibration version (None: too little data, the
    calibration stays).  Returns the loop's document (``iterations``: one entry per iteration)."""
    target, window, normal = requested(proto)
    first = run(proto)
    iterations = [_entry(0, first, proto, target, window, normal, None)]
    iterations[0]["baseline"] = dict(_brief(iterations[0]), run_dir=first["run_dir"],
                                     displacement=float(proto.task.displacement))
    cal = proto.calibration_path()
    model_summary, base_proto, base_summary = first, proto, first
    stopped = _stopped(0, "iteration 0", first)
    for i in range(1, k + 1):
        if stopped is not None:
            break
        log(f"iteration {i}/{k}: identify {model_summary['run_dir']}")
        new_cal, ident = identify([Path(model_summary["run_dir"])], cal)
        if new_cal is not None:
            cal = Path(new_cal)
        log(f"iteration {i}/{k}: re-plan with {cal}")
        p_model = calibrated(proto, cal)
        model_summary = run(p_model)
        entry = _entry(i, model_summary, p_model, target, window, normal, ident)
        entry["calibration_written"] = None if new_cal is None else str(new_cal)
        stopped = _stopped(i, "identify + re-plan", model_summary)
        if baseline and stopped is None:
            done = judged(base_summary, target, window, normal)["along_m"]
            along = float(np.mean(done)) if done else 0.0     # nothing measured: no shift
            base_proto = shifted(base_proto, along)
            log(f"iteration {i}/{k}: baseline asks for {base_proto.task.displacement:.4f} m")
            base_summary = run(base_proto)
            b = judged(base_summary, target, window, normal)
            entry["baseline"] = dict(_brief(b), run_dir=base_summary["run_dir"],
                                     displacement=float(base_proto.task.displacement),
                                     status=base_summary["status"])
            stopped = _stopped(i, "run-to-run shift", base_summary)
        else:
            entry["baseline"] = None
        iterations.append(entry)
    if stopped is not None:
        log(f"the loop stopped at iteration {stopped['iteration']} ({stopped['loop']}): "
            f"{stopped['status']}: {stopped['message']}")
    return {"protocol": proto.name, "target": target.tolist(), "window": window,
            "reality": _reality(proto), "k": int(k), "iterations": iterations,
            "stopped": stopped}


def _stopped(i: int, loop: str, summary: dict) -> dict | None:
    """None if the run completed, else where and why the loop stops."""
    if summary.get("status") == "completed":
        return None
    return {"iteration": i, "loop": loop, "status": summary.get("status"),
            "message": summary.get("message", ""), "run_dir": summary.get("run_dir")}


def _brief(j: dict) -> dict:
    return {"error_m": j["error_m"], "inside": j["inside"], "repetitions": j["repetitions"],
            "errors_m": j["errors_m"], "along_m": j["along_m"]}


def _entry(i, summary, proto, target, window, normal, ident) -> dict:
    j = judged(summary, target, window, normal)
    return {"iteration": i, "run_dir": summary["run_dir"], "status": summary["status"],
            "message": summary.get("message", ""),
            "calibration": str(proto.calibration_path()),
            "parameters": summary.get("plan", {}).get("parameters")
            or summary.get("calibration", {}),
            "identified": None if ident is None else ident.get("parameters"),
            **_brief(j)}


def _reality(proto):
    sim = getattr(proto, "sim", None)
    return None if sim is None else getattr(sim, "reality", None)


def write(doc: dict, folder: Path) -> Path:
    path = Path(folder) / "iterations.json"
    path.write_text(json.dumps(doc, indent=1, default=float))
    return path
