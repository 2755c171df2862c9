"""`lab report`: synthetic run folders written with lab.logs.recorder after the runner's contract,
reported from their MCAP files alone (figures, CSVs, self-contained HTML, KF/RTS force)."""
from __future__ import annotations

import html
import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from lab import report as R
from lab.logs.recorder import Recorder, read_recording
from planners import plan as plan_file
from planners.plan import Plan, PlanError, reference
from planners.problem import RobotConfig, build_robot

REPO = Path(__file__).resolve().parents[1]
NAMES = ("J1", "J2", "J3", "J4", "J5")
H, N = 0.05, 21                      # plan: 21 stages over 1 s
LAM, CONTACT_STAGE = 20.0, 10        # planned impulse 20 N × 0.05 s = 1 N·s at t = 0.5 s
PULSE_AREA, PULSE_WIDTH, PULSE_T0 = 1.0, 0.04, 0.5
PULSE_PEAK = PULSE_AREA * math.pi / (2 * PULSE_WIDTH)       # half-sine: area = 2 A w / π
OFFSETS = np.array([0.01, -0.02, 0.005, 0.0, 0.015])        # measured q − reference [rad]
NOISE = 0.5                                                 # F/T noise per axis [N]
START = (0.0, -0.665)
DIRECTION = np.array([0.3, -0.95, 0.1]) / np.linalg.norm([0.3, -0.95, 0.1])

BLOCK_POSE = {"title": "lab.BlockPose", "type": "object",
              "properties": {"timestamp": {"type": "object"}, "x": {"type": "number"},
                             "y": {"type": "number"}, "yaw": {"type": "number"}}}
OUTCOME = {"title": "lab.Outcome", "type": "object"}


@pytest.fixture(scope="module")
def robot():
    return build_robot(RobotConfig())


@pytest.fixture(scope="module")
def plan(robot) -> Plan:
    t = np.arange(N) * H
    q0 = np.array(RobotConfig().q_start)
    s = t / t[-1]
    q = q0 + np.outer(s, [0.15, 0.25, -0.3, 0.1, 0.05])
    v = np.tile([0.15, 0.25, -0.3, 0.1, 0.05], (N, 1)) / t[-1]
    lam = np.zeros(N)
    lam[CONTACT_STAGE] = LAM
    tool = np.array([robot.fk_tool(qi) for qi in q])
    slide = 0.6 * (t - PULSE_T0) / (t[-1] - PULSE_T0)
    block_y = np.where(t <= PULSE_T0, START[1], START[1] - slide)
    return Plan(t=t, tau=np.zeros((N, 5)), q=q, v=v, q_obj=np.zeros((N, 3)), v_obj=np.zeros((N, 3)),
                lam=lam, friction=np.zeros(N), phi=np.full(N, 0.01), psi=np.zeros(N),
                joint_names=NAMES, object_coordinates=("x", "y", "yaw"), status="solved",
                signals={"tool_x": tool[:, 0], "tool_y": tool[:, 1], "tool_z": tool[:, 2],
                         "block_x": np.full(N, START[0]), "block_y": block_y},
                target=(START[0], START[1] - 0.6), window=0.1)


def _plan_bytes(plan: Plan, tmp: Path) -> bytes:
    return plan_file.save(plan, tmp / "tmp.plan.json").read_bytes()


def _pulse(t):
    inside = (t >= PULSE_T0) & (t <= PULSE_T0 + PULSE_WIDTH)
    return np.where(inside, PULSE_PEAK * np.sin(np.pi * (t - PULSE_T0) / PULSE_WIDTH), 0.0)


def _write_file(path: Path, plan: Plan, plan_bytes: bytes, proto_text: str, *, protocol: str,
                step: str, rep: int, k: float = 1.0, offsets=OFFSETS, error: float | None = None,
                seed: int = 0, t_base: int = 7_000_000_000, with_force: bool = True,
                attach: tuple[str, ...] = ("protocol.yaml", "plan.json", "calibration.yaml")):
    rng = np.random.default_rng(seed)
    with Recorder(path, time_ns=lambda: t_base) as rec:
        rec.register_schema("lab.BlockPose", BLOCK_POSE)
        rec.register_schema("lab.Outcome", OUTCOME)
        rec.add_metadata("run", {"protocol": protocol, "step": step, "repetition": str(rep),
                                 "k": str(k), "rig": "sim"})
        for name, media, data in (("protocol.yaml", "application/yaml", proto_text.encode()),
                                  ("plan.json", "application/json", plan_bytes),
                                  ("calibration.yaml", "application/yaml", b"mu_s: 0.13\n")):
            if name in attach:
                rec.add_attachment(name, media, data, t_base)
        rec.log_event("arm", "drives armed", t_base - 400_000_000)
        ns = lambda t: t_base + int(round(t * 1e9))                    # noqa: E731
        horizon = plan.t[-1]
        # arming and placing before the trajectory (every 10 ms): large deviations from the
        # reference and a placement force that neither tracking error nor impulse may count
        for t in np.arange(-3.0, -0.35, 0.01):
            q_place = np.asarray(plan.q[0]) + 0.3 * math.sin(t)
            rec.log_reference(NAMES, q_place, np.zeros(5), [50] * 5, [1] * 5, np.zeros(5), ns(t))
            rec.log_joint_states(NAMES, q_place + 0.2, np.zeros(5), np.zeros(5), ns(t))
            if with_force:
                bump = 5.0 if -2.0 < t < -1.8 else 0.0
                rec.log_wrench(ns(t), [0.0, -bump, 0.0, 0.0, 0.0, 0.0])
        for i in range(-300, int(horizon * 1000) + 201):
            t = i * 1e-3
            if i == 0:
                rec.log_event("trajectory_start", "go", ns(0.0))
            if i == int(round(horizon * 1000)):
                rec.log_event("trajectory_end", "done", ns(t))
            r = reference(plan, max(t, 0.0))
            rec.log_reference(NAMES, r.q, r.v, [50] * 5, [1] * 5, r.tau, ns(t))
            rec.log_joint_states(NAMES, r.q + offsets, r.v, r.tau, ns(t))
            if with_force:
                f = _pulse(np.array(t)) * DIRECTION + rng.normal(0.0, NOISE, 3)
                rec.log_wrench(ns(t), [*f, 0.0, 0.0, 0.0], rdt_sequence=i + 301)
            if i % 10 == 0:
                y = float(np.interp(max(t, 0.0), plan.t, plan.signals["block_y"]))
                rec.log("/block/pose", {"timestamp": {"sec": 0, "nsec": 0}, "x": START[0],
                                        "y": y, "yaw": 0.0}, ns(t), schema_name="lab.BlockPose")
        if error is not None:
            planned = [float(plan.signals["block_x"][-1]), float(plan.signals["block_y"][-1])]
            final = [planned[0], planned[1] + error]                # fell short by `error`
            rec.log("/outcome", {"final_position": final, "planned_final_position": planned,
                                 "target": list(plan.target), "window": plan.window,
                                 "error_m": error, "within_target": error <= plan.window},
                    ns(horizon + 0.2), schema_name="lab.Outcome")
        for t in np.arange(horizon + 0.25, horizon + 3.0, 0.01):       # the move back to start
            rec.log_joint_states(NAMES, np.asarray(plan.q[-1]) - 0.4, np.zeros(5), np.zeros(5),
                                 ns(t))


def make_run_dir(root: Path, plan: Plan, *, protocol: str = "exp2",
                 errors=(0.02, 0.04, 0.15), ladder=(2.0, 1.5, 1.0), stamp="20250101T120000Z",
                 seed=0) -> Path:
    d = root / f"{stamp}-{protocol}"
    d.mkdir(parents=True)
    doc = yaml.safe_load((REPO / "protocols" / "exp2.yaml").read_text())
    doc["name"] = protocol
    proto_text = yaml.safe_dump(doc)
    pb = _plan_bytes(plan, root)
    for k in ladder:
        scaled = plan_file.time_scaled(plan, k, lambda q: np.zeros(5))
        _write_file(d / f"time_scaling_k{k:.2f}.mcap", scaled, _plan_bytes(scaled, root),
                    proto_text, protocol=protocol, step="time_scaling", rep=1, k=k,
                    offsets=OFFSETS / k, with_force=False)
    _write_file(d / "place_block_rep01.mcap", plan, pb, proto_text, protocol=protocol,
                step="place_block", rep=1, with_force=False)
    for i, e in enumerate(errors, start=1):
        _write_file(d / f"execute_rep{i:02d}.mcap", plan, pb, proto_text, protocol=protocol,
                    step="execute", rep=i, offsets=OFFSETS * i, error=e, seed=seed * 100 + i,
                    t_base=7_000_000_000 + i * 10_000_000_000)
    # the files the runner writes next to the recordings: the report must not need them
    (d / "protocol.yaml").write_text(proto_text)
    (d / "calibration.yaml").write_text("mu_s: 0.13\n")
    (d / "plan.plan.json").write_bytes(pb)
    (d / "summary.json").write_text(json.dumps({"protocol": protocol}))
    return d


def _hide_side_files(d: Path) -> None:
    """Rename plan and summary away and leave a corrupt plan file where the plan was."""
    for name in ("plan.plan.json", "summary.json", "protocol.yaml", "calibration.yaml"):
        (d / name).rename(d / f"{name}.bak")
    (d / "plan.plan.json").write_text("{ not a plan")


@pytest.fixture(scope="module")
def single(tmp_path_factory, plan):
    root = tmp_path_factory.mktemp("runs")
    d = make_run_dir(root, plan)
    _hide_side_files(d)
    return d, R.build_report([d])


# ------------------------------------------------------------------------------ tests
def test_report_from_mcap_alone_one_row_per_repetition(single):
    d, rep = single
    assert rep.out_dir == d / "report" and rep.html == d / "report" / "report.html"
    df = pd.read_csv(rep.csv["repetitions"])
    assert list(df.columns[:len(R.REPETITION_COLUMNS)]) == list(R.REPETITION_COLUMNS)
    assert len(df) == 3 and list(df["repetition"]) == [1, 2, 3]     # place_block ignored
    assert set(df["protocol"]) == {"exp2"} and set(df["run"]) == {d.name}
    np.testing.assert_allclose(df["error_m"], [0.02, 0.04, 0.15])
    assert list(df["within_target"]) == [True, True, False]
    np.testing.assert_allclose(df["final_y"], [-1.265 + e for e in (0.02, 0.04, 0.15)])
    np.testing.assert_allclose(df["final_x"], 0.0, atol=1e-12)
    np.testing.assert_allclose(df["impulse_plan_Ns"], LAM * H)
    np.testing.assert_allclose(df["impulse_measured_Ns"], PULSE_AREA, rtol=0.03)
    np.testing.assert_allclose(df["peak_force_N"], PULSE_PEAK, rtol=0.06)
    np.testing.assert_allclose(df["max_tracking_error_rad"], [0.02, 0.04, 0.06], rtol=1e-6)
    np.testing.assert_allclose(df["max_err_J1_rad"], [0.01, 0.02, 0.03], rtol=1e-6)
    np.testing.assert_allclose(df["noise_std_N"], NOISE, rtol=0.1)
    assert df["complete"].all() and df["outcome"].all()
    assert (df["max_tool_error_m"] > 0).all() and (df["max_tool_error_m"] < 0.1).all()


def test_per_protocol_summary(single):
    _, rep = single
    s = pd.read_csv(rep.csv["summary"])
    assert len(s) == 1
    row = s.iloc[0]
    errs = np.array([0.02, 0.04, 0.15])
    assert row["protocol"] == "exp2" and row["repetitions"] == 3 and row["with_outcome"] == 3
    assert row["error_mean_m"] == pytest.approx(errs.mean())
    assert row["error_std_m"] == pytest.approx(errs.std(ddof=1))
    assert row["error_min_m"] == pytest.approx(0.02) and row["error_max_m"] == pytest.approx(0.15)
    assert row["success_count"] == 2


def test_time_scaling_ladder(single):
    _, rep = single
    lad = pd.read_csv(rep.csv["time_scaling"]).sort_values("k")
    assert list(lad["k"]) == [1.0, 1.5, 2.0]
    for j, name in enumerate(NAMES):
        np.testing.assert_allclose(lad[f"max_err_{name}_rad"], abs(OFFSETS[j]) / lad["k"],
                                   atol=1e-9)
    np.testing.assert_allclose(lad["max_tracking_error_rad"], 0.02 / lad["k"], rtol=1e-6)


def test_figures_and_self_contained_html(single):
    d, rep = single
    slug = d.name
    expected = {f"{slug}_joints", f"{slug}_tool", f"{slug}_force", f"{slug}_time_scaling",
                "final_error"}
    assert set(rep.figures) == expected                         # one folder: no per-experiment
    for p in rep.figures.values():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
    text = rep.html.read_text()
    assert text.count('src="data:image/png;base64,') == len(expected)
    assert "src=\"" not in text.replace('src="data:image/png;base64,', "")   # nothing external
    assert "<table" in text and "impulse_measured_Ns" in text


def test_kalman_rts_smoothing_beats_raw_and_keeps_the_peak():
    rng = np.random.default_rng(42)
    t = np.arange(-0.3, 1.2, 1e-3)
    truth = _pulse(t)
    F = truth[:, None] * DIRECTION + rng.normal(0.0, NOISE, (len(t), 3))
    est = R.smooth_force(t, F, pre_contact=t < PULSE_T0 - 0.1)
    assert est.sigma == pytest.approx(NOISE, rel=0.1) and "pre-contact" in est.sigma_source
    assert est.peak == pytest.approx(PULSE_PEAK, rel=0.05)
    assert abs(est.peak_t - (PULSE_T0 + PULSE_WIDTH / 2)) < 0.005
    rmse_raw = np.sqrt(np.mean((np.linalg.norm(F, axis=1) - truth) ** 2))
    rmse_smooth = np.sqrt(np.mean((est.magnitude - truth) ** 2))
    assert rmse_smooth < 0.6 * rmse_raw
    assert est.impulse == pytest.approx(PULSE_AREA, rel=0.03)
    assert len(est.windows) == 1
    a, b = est.windows[0]
    assert a < PULSE_T0 < PULSE_T0 + PULSE_WIDTH < b < PULSE_T0 + 0.2
    # without a pre-contact mask: robust noise estimate from the differences
    est2 = R.smooth_force(t, F)
    assert est2.sigma == pytest.approx(NOISE, rel=0.15)
    assert est2.impulse == pytest.approx(PULSE_AREA, rel=0.05)


def test_bandwidth_follows_the_signal():
    """Maximum likelihood picks a wide band for an impact and a narrow one for a slow push."""
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 1.0, 1e-3)
    bands = {}
    for width in (0.008, 0.3):
        truth = np.where((t > 0.4) & (t < 0.4 + width), 30 * np.sin(np.pi * (t - 0.4) / width), 0)
        F = truth[:, None] * DIRECTION + rng.normal(0, NOISE, (len(t), 3))
        bands[width] = R.smooth_force(t, F, pre_contact=t < 0.3).bandwidth_hz
    assert bands[0.008] >= 4 * bands[0.3]


def test_kalman_rts_on_a_constant_is_unbiased():
    t = np.arange(0, 1, 1e-3)
    z = 3.0 + np.random.default_rng(1).normal(0, 0.5, len(t))
    x, _ = R.kalman_rts(t, z, 0.5, R.q_from_bandwidth(5.0, 0.5, 1e-3))
    assert x.shape == z.shape and abs(np.mean(x) - 3.0) < 0.05 and np.std(x) < 0.25


def test_several_run_dirs_per_experiment_plot(tmp_path, plan):
    a = make_run_dir(tmp_path, plan, protocol="exp1", errors=(0.05, 0.07), ladder=(),
                     stamp="20250101T100000Z", seed=1)
    b = make_run_dir(tmp_path, plan, protocol="exp3", errors=(0.01, 0.03), ladder=(),
                     stamp="20250101T110000Z", seed=2)
    rep = R.build_report([a, b])
    assert rep.out_dir.parent == tmp_path and rep.out_dir.name.startswith("report-")
    assert "final_error_by_experiment" in rep.figures
    assert rep.figures["final_error_by_experiment"].is_file()
    assert {f"{a.name}_force", f"{b.name}_force"} <= set(rep.figures)
    assert "time_scaling" not in rep.csv                              # no ladder files
    df = pd.read_csv(rep.csv["repetitions"])
    assert len(df) == 4 and list(df["run"]) == [a.name] * 2 + [b.name] * 2
    s = pd.read_csv(rep.csv["summary"]).set_index("protocol")
    assert s.loc["exp1", "error_mean_m"] == pytest.approx(0.06)
    assert s.loc["exp3", "error_mean_m"] == pytest.approx(0.02)
    assert s.loc["exp3", "success_count"] == 2
    assert rep.html.read_text().count("data:image/png;base64,") == len(rep.figures)


def test_truncated_recordings_are_still_reported(tmp_path, single):
    src, _ = single
    d = tmp_path / "20250102T000000Z-exp2"
    d.mkdir()
    shutil.copy(src / "execute_rep01.mcap", d / "execute_rep01.mcap")
    data = (src / "execute_rep02.mcap").read_bytes()
    (d / "execute_rep02.mcap").write_bytes(data[: len(data) // 2])   # killed mid-run
    (d / "execute_rep03.mcap").write_bytes(data[:40])                 # killed at once
    cut = read_recording(d / "execute_rep02.mcap")
    whole = read_recording(src / "execute_rep02.mcap")
    assert not cut.complete and 0 < len(cut.messages) < len(whole.messages)

    run = R.load_run(d)
    empty = next(f for f in run.executes if f.repetition == 3)
    assert not empty.complete and empty.n_messages == 0
    assert empty.plan is not None and empty.plan_source == "sibling execute_rep01.mcap"

    rep = R.build_report([d], tmp_path / "out")
    assert rep.html == tmp_path / "out" / "report.html" and str(rep) == str(rep.html)
    df = pd.read_csv(rep.csv["repetitions"])
    assert len(df) == 3 and list(df["repetition"]) == [1, 2, 3]
    full, torn = df.iloc[0], df.iloc[1]
    assert bool(full["complete"]) and full["error_m"] == pytest.approx(0.02)
    assert not bool(torn["complete"]) and not bool(torn["outcome"])
    assert math.isnan(torn["error_m"]) and pd.isna(torn["within_target"])
    assert math.isnan(torn["final_x"])
    assert torn["impulse_plan_Ns"] == pytest.approx(LAM * H)          # plan still attached
    assert 0.0 < torn["data_end_s"] < full["data_end_s"]
    if torn["data_end_s"] < (CONTACT_STAGE + 1) * H + R.CONTACT_PAD_S:  # contact cut off
        assert math.isnan(torn["impulse_measured_Ns"]) and math.isnan(torn["peak_force_N"])
    else:
        assert torn["impulse_measured_Ns"] == pytest.approx(PULSE_AREA, rel=0.03)
    assert df.iloc[2]["impulse_plan_Ns"] == pytest.approx(LAM * H)    # borrowed plan
    assert math.isnan(df.iloc[2]["max_tracking_error_rad"])
    s = pd.read_csv(rep.csv["summary"]).iloc[0]
    assert s["repetitions"] == 3 and s["with_outcome"] == 1
    text = rep.html.read_text()
    assert "truncated" in text.lower() and "execute_rep02.mcap" in text
    assert "final_error" in rep.figures


def test_sparse_recordings_give_what_they_can(tmp_path, plan):
    """A run stopped after time scaling (no execute yet), and an execute file without F/T
    samples, protocol or plan attachments: reported, with the missing parts left empty."""
    d = tmp_path / "20250103T000000Z-exp2"
    d.mkdir()
    proto_text = yaml.safe_dump({"name": "exp2"})
    _write_file(d / "time_scaling_k1.00.mcap", plan, _plan_bytes(plan, tmp_path), proto_text,
                protocol="exp2", step="time_scaling", rep=1, with_force=False)
    rep = R.build_report([d])
    assert rep.repetitions.empty and "final_error" not in rep.figures
    assert list(pd.read_csv(rep.csv["time_scaling"])["k"]) == [1.0]
    assert f"{d.name}_time_scaling" in rep.figures and rep.html.is_file()

    e = tmp_path / "20250103T010000Z-exp2"
    e.mkdir()
    _write_file(e / "execute_rep01.mcap", plan, b"", "", protocol="exp2", step="execute", rep=1,
                error=0.05, with_force=False, attach=())
    rep = R.build_report([e])
    row = rep.repetitions.iloc[0]
    assert row["error_m"] == pytest.approx(0.05) and math.isnan(row["impulse_plan_Ns"])
    assert math.isnan(row["impulse_measured_Ns"]) and math.isnan(row["peak_force_N"])
    assert row["max_tracking_error_rad"] == pytest.approx(0.02)       # vs the recorded reference
    assert set(rep.figures) == {f"{e.name}_joints", "final_error"}   # no F/T, no robot model
    assert "no protocol attachment" in rep.html.read_text()


def test_plan_from_bytes(plan, tmp_path):
    p = R.plan_from_bytes(_plan_bytes(plan, tmp_path))
    np.testing.assert_allclose(p.lam, plan.lam)
    assert p.joint_names == NAMES
    with pytest.raises(PlanError, match="rep01.mcap: plan.json"):
        R.plan_from_bytes(b"{}", "rep01.mcap: plan.json")


def test_bad_inputs_raise_report_error(tmp_path):
    with pytest.raises(R.ReportError, match="no such run folder"):
        R.build_report([tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(R.ReportError, match="no MCAP files"):
        R.build_report([tmp_path / "empty"])
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "execute_rep01.mcap").write_bytes(b"definitely not mcap")
    with pytest.raises(R.ReportError, match="no readable"):
        R.build_report([tmp_path / "junk"])


def _lab(*args, cwd):
    return subprocess.run([sys.executable, "-m", "lab.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def test_cli_bad_path_exits_2_without_traceback(tmp_path):
    r = _lab("report", str(tmp_path / "missing"), cwd=REPO)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "no such run folder" in r.stderr
    assert str(tmp_path / "missing") in r.stderr and r.stdout == ""


def test_cli_empty_folder_and_success(tmp_path, plan, capsys):
    from lab.cli import main

    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert "no MCAP files" in err and str(tmp_path / "empty") in err
    d = make_run_dir(tmp_path, plan, errors=(0.02,), ladder=())
    out = tmp_path / "rep"
    assert main(["report", str(d), "--out", str(out)]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert printed[-1] == str(out / "report.html")
    assert (out / "report.html").is_file() and (out / "repetitions.csv").is_file()


# ------------------------------------------------------------------------------ in a browser
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
#: written into the page after load: the viewport, the page's width, each image and table
_MEASURE = """<script>window.addEventListener("load", () => {
  const vw = document.documentElement.clientWidth, out = {viewport: vw,
    scroll_width: document.documentElement.scrollWidth, images: [], tables: []};
  for (const im of document.images) out.images.push({alt: im.alt, loaded: im.complete &&
    im.naturalWidth > 0, right: im.getBoundingClientRect().right});
  for (const t of document.querySelectorAll("table")) out.tables.push({
    right: t.getBoundingClientRect().right, scroll: t.scrollWidth, client: t.clientWidth});
  const pre = document.createElement("pre");
  pre.id = "measured"; pre.textContent = JSON.stringify(out); document.body.append(pre);
});</script>"""


def _measure_in_chromium(page: Path, tmp: Path, width: int) -> dict:
    probe = tmp / f"probe_{width}.html"
    probe.write_text(page.read_text().replace("</body>", _MEASURE + "</body>"))
    r = subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                        "--no-first-run", "--disable-background-networking",
                        "--disable-component-update", "--disable-sync",
                        f"--user-data-dir={tmp / f'profile_{width}'}",
                        f"--window-size={width},900", "--virtual-time-budget=10000",
                        "--dump-dom", probe.as_uri()],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    found = re.search(r'<pre id="measured">(.*?)</pre>', r.stdout, re.S)
    assert found, "the measuring script did not run: " + r.stdout[-500:]
    return json.loads(html.unescape(found.group(1)))


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (`make test` installs it "
                                               "as root: apt-get install -y chromium)")
@pytest.mark.parametrize("width", [1280, 800])
def test_report_page_in_headless_chromium(single, tmp_path, width):
    """Every figure loads and nothing is wider than the window: no sideways scrolling."""
    _, rep = single
    m = _measure_in_chromium(rep.html, tmp_path, width)
    assert len(m["images"]) == len(rep.figures)
    assert all(im["loaded"] for im in m["images"]), m["images"]
    assert m["scroll_width"] <= m["viewport"], m
    assert all(im["right"] <= m["viewport"] + 0.5 for im in m["images"]), m["images"]
    assert m["tables"] and all(t["scroll"] <= t["client"] and t["right"] <= m["viewport"] + 0.5
                               for t in m["tables"]), m["tables"]


def test_extra_sections_are_appended(tmp_path, plan):
    """The hook for optional sections: a ready Section, and a function of the repetitions
    table that draws its own figure (or returns None to add nothing)."""
    d = make_run_dir(tmp_path, plan, errors=(0.02, 0.06), ladder=())
    png = tmp_path / "overlay.png"

    def overlay(reps: pd.DataFrame, out: Path):
        from matplotlib.figure import Figure
        fig = Figure(figsize=(4, 3))
        fig.subplots().hist(reps["error_m"])
        fig.savefig(png)
        return R.Section("Predicted against measured", f"{len(reps)} repetitions",
                         [(png, "look for the measured errors inside the predicted spread")])

    rep = R.build_report([d], extra=[R.Section("Notes", "a plain paragraph"), overlay,
                                     lambda reps, out: None])
    text = rep.html.read_text()
    assert text.index("<h2>Notes</h2>") < text.index("<h2>Predicted against measured</h2>")
    assert "2 repetitions" in text and "inside the predicted spread" in text
    assert text.count("data:image/png;base64,") == len(rep.figures) + 1


def test_metrics_import_no_plotting_or_tables():
    """Runner and `lab sim` use lab.report.metrics; it must not drag in matplotlib or pandas."""
    code = ("import sys, lab.report.metrics, lab.procedure.runner, lab.sim.sim; "
            "print(sorted({'matplotlib', 'pandas'} & set(sys.modules)))")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                       timeout=120, check=True)
    assert r.stdout.strip() == "[]", r.stdout
