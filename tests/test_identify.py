"""`lab identify`: the estimators recover known parameters from synthetic data (inside their
95 % intervals), the command's exit codes, and --write never overwrites a calibration."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pytest
import yaml

from calibration import identify as est
from calibration.identify_fits import Estimate, NotIdentified
from lab.identify import extract
from lab.identify.recorded import Recorded
from lab.logs.recorder import Recorder
from planners import plan as plan_file
from planners.constants import GRAVITY
from planners.plan import Plan
from planners.problem import RobotConfig, build_robot

REPO = Path(__file__).resolve().parents[1]
NAMES = ("J1", "J2", "J3", "J4", "J5")
PERIOD = 1e-3
SUBSTEPS = 5


# ============================================================================ the object
def _slides(mu_k, rng, n=5, noise=2e-4):
    out = []
    for i in range(n):
        v0 = rng.uniform(0.8, 1.2)
        T = v0 / (mu_k * GRAVITY)
        t = np.arange(0.0, T + 0.2, 0.01)                 # 100 Hz poses, past the stop
        tt = np.minimum(t, T)
        s = v0 * tt - 0.5 * mu_k * GRAVITY * tt ** 2 + rng.normal(0, noise, len(t))
        out.append(est.Slide(t + 3.0 * i, s, f"slide {i}"))
    return out


def test_mu_k_from_slides_inside_its_interval_and_the_interval_is_honest():
    mu_k = 0.27
    first = est.mu_k_from_slides(_slides(mu_k, np.random.default_rng(1)))
    assert isinstance(first, Estimate) and first.contains(mu_k), first
    assert first.ci95[1] - first.ci95[0] < 0.05 * mu_k      # informative, not just wide
    covered = sum(est.mu_k_from_slides(_slides(mu_k, np.random.default_rng(s))).contains(mu_k)
                  for s in range(40))
    assert covered >= 34                     # 95 % nominal: ≥ 85 % of 40 (binomial tail 1e-3)


def test_mu_k_not_identified_without_a_slide():
    still = [est.Slide(np.arange(0, 1, 0.01), np.full(100, 0.3))]
    r = est.mu_k_from_slides(still)
    assert isinstance(r, NotIdentified) and "slide" in r.why


def test_mu_k_from_displacement_recovers_v2_over_2gd():
    rng = np.random.default_rng(2)
    mu_k = 0.2
    v = rng.uniform(0.8, 1.2, 6)
    d = v ** 2 / (2 * GRAVITY * mu_k) * (1 + rng.normal(0, 0.03, 6))
    r = est.mu_k_from_displacement(list(v), list(d))
    assert r.contains(mu_k) and abs(r.value - mu_k) < 0.02


def test_restitution_and_impulse_ratio():
    rng = np.random.default_rng(3)
    eps = 0.35
    vt = rng.uniform(0.5, 1.5, 8)                   # tool towards the resting block
    ta = rng.uniform(0.2, 0.6, 8)                   # tool after, block after by (4.19)
    oa = ta + eps * vt + rng.normal(0, 0.01, 8)
    r = est.restitution(vt, ta, np.zeros(8), oa)
    assert r.contains(eps)
    jp = rng.uniform(0.5, 2.0, 6)
    r = est.impulse_ratio(list(0.8 * jp + rng.normal(0, 0.02, 6)), list(jp))
    assert r.contains(0.8) and not r.contains(1.0)


def test_breakaway_seen_only_when_the_force_is_resolved():
    m, mu_s = 1.4, 0.2
    t_f = np.arange(0, 2, 1e-3)
    ramp = 2.0 * t_f                                             # a slow pull: 2 N/s
    t_p = np.arange(0, 2, 0.01)
    start = mu_s * m * GRAVITY / 2.0                             # breaks away here
    s = np.where(t_p > start, 0.5 * 0.05 * (t_p - start) ** 2, 0.0)      # creeping off
    r = est.mu_s_from_breakaway(t_f, ramp, t_p, s, m)
    assert isinstance(r, Estimate) and abs(r.value - mu_s) < 0.02
    impact = np.where((t_f > 0.5) & (t_f < 0.505), 80.0, 0.0)
    s2 = np.where(t_p > 0.505, t_p - 0.505, 0.0)
    assert isinstance(est.mu_s_from_breakaway(t_f, impact, t_p, s2, m), NotIdentified)
    pushed = np.where(t_p > start, 0.5 * 4.0 * (t_p - start) ** 2, 0.0)   # m a ≫ 0.2 F
    r = est.mu_s_from_breakaway(t_f, ramp, t_p, pushed, m)
    assert isinstance(r, NotIdentified) and "accelerates" in r.why


# ============================================================================ the arm
@pytest.fixture(scope="module")
def robot():
    return build_robot(RobotConfig())


def _simulate_arm(robot, scale, coulomb, viscous, seconds=4.0):
    """The model's own forward dynamics under a PD + gravity law whose delivered torque is
    scale·τ minus joint friction; the drive reports τ (quantized like 12-bit MIT replies) one
    period late, as the emulated drives do."""
    n = int(seconds / PERIOD)
    q0 = np.array(RobotConfig().q_start)
    amp = np.array([0.5, 0.3, 0.4, 0.6, 0.8])
    w = 2 * np.pi * np.array([0.6, 0.45, 0.7, 0.9, 1.1])
    q, v = q0.copy(), np.zeros(5)
    T, Q, V, TAU = [], [], [], []
    tau_prev = np.zeros(5)
    for k in range(n):
        t = k * PERIOD
        T.append(t), Q.append(q.copy()), V.append(v.copy()), TAU.append(tau_prev.copy())
        ref = q0 + amp * np.sin(w * t)
        vref = amp * w * np.cos(w * t)
        tau = robot.gravity(q) + 30.0 * (ref - q) + 1.0 * (vref - v)
        tau = np.round(tau / 0.02) * 0.02                      # reply quantization
        for _ in range(SUBSTEPS):               # the plant between two commands (torque held)
            applied = scale * tau - coulomb * np.tanh(v / 0.01) - viscous * v
            v = v + PERIOD / SUBSTEPS * robot.aba(q, v, applied)
            q = q + PERIOD / SUBSTEPS * v
        tau_prev = tau
    Q = np.round(np.array(Q) / 4e-4) * 4e-4                  # 16-bit positions
    return np.array(T), Q, np.array(V), np.array(TAU)


def _recorded(t, q, v, tau):
    z = np.zeros((0, 3))
    return Recorded(path=Path("synthetic.mcap"), step="time_scaling", repetition=None, k=1.0,
                    rig="sim", plan=None, protocol_doc=None, joint_names=NAMES, t_js=t, q=q,
                    v=v, tau=tau, t_ref=t, p_ref=q, v_ref=v, kp=q * 0, kd=q * 0, ff=tau,
                    t_ft=np.zeros(0), force=z, t_block=np.zeros(0), block=z, outcome=None,
                    t_end=float(t[-1]))


def test_joint_friction_and_scale_recovered_from_the_models_own_dynamics(robot):
    scale = np.array([0.9, 1.1, 0.95, 1.05, 0.92])
    coulomb = np.array([0.3, 0.5, 0.4, 0.1, 0.05])
    viscous = np.array([0.2, 0.4, 0.3, 0.05, 0.02])
    t, q, v, tau = _simulate_arm(robot, scale, coulomb, viscous)
    s = extract.joint_samples([_recorded(t, q, v, tau)], robot, PERIOD, PERIOD)
    found, missing = est.joint_friction(s.tau_model, s.tau, s.v, NAMES, s.t, s.groups, s.sign)
    assert not missing
    got = {e.name: e for e in found}
    for j, name in enumerate(NAMES):
        for field, truth in (("torque_scale", scale), ("joint_coulomb", coulomb),
                             ("joint_viscous", viscous)):
            e = got[f"{field}.{name}"]
            assert e.contains(truth[j]), (e.name, e.value, e.ci95, truth[j])
        assert not got[f"torque_scale.{name}"].contains(1.0) or abs(scale[j] - 1) < 0.03


def test_joint_friction_not_identified_without_motion():
    n = 500
    z = np.zeros((n, 5))
    found, missing = est.joint_friction(z, z + 1.0, z, NAMES)
    assert not found and all("free motion" in m.why for m in missing)


def _commands(latency, rng, seconds=3.0):
    t = np.arange(0, seconds, PERIOD)
    w = 2 * np.pi * np.array([1.3, 0.8, 2.1, 1.7, 0.5])
    p = lambda tt: 0.4 * np.sin(np.outer(tt, w))                     # noqa: E731
    vr = lambda tt: 0.4 * w * np.cos(np.outer(tt, w))                # noqa: E731
    ff = lambda tt: 2.0 * np.cos(np.outer(tt, 1.5 * w))              # noqa: E731
    q = lambda tt: 0.35 * np.sin(np.outer(tt - 0.03, w))             # the arm lags behind
    vq = lambda tt: 0.35 * w * np.cos(np.outer(tt - 0.03, w))        # noqa: E731
    kp, kd = np.full((len(t), 5), 50.0), np.full((len(t), 5), 2.0)
    tr, ts = t - PERIOD - latency, t - PERIOD                        # reply one period late
    tau = 50.0 * (p(tr) - q(ts)) + 2.0 * (vr(tr) - vq(ts)) + ff(tr)
    tau = np.round(tau / 0.02) * 0.02 + rng.normal(0, 0.01, tau.shape)
    return est.Commands(t, p(t), vr(t), kp, kd, ff(t), t, q(t), vq(t), tau)


@pytest.mark.parametrize("latency", [0.0, 0.0034])
def test_latency_recovered_below_one_period(latency):
    e, d_state = est.latency([_commands(latency, np.random.default_rng(4))], PERIOD)
    assert isinstance(e, Estimate) and e.contains(latency), (e.value, e.ci95)
    assert e.ci95[1] - e.ci95[0] < PERIOD                     # resolution below one period
    assert abs(d_state - PERIOD) < 0.2 * PERIOD


def test_latency_not_identified_with_too_few_samples():
    c = _commands(0.0, np.random.default_rng(5), seconds=0.05)
    e, _ = est.latency([c], PERIOD)
    assert isinstance(e, NotIdentified)


# ============================================================================ the command
H, N, MU_K, V0, T_HIT = 0.05, 21, 0.3, 1.2, 0.5


def _plan() -> Plan:
    t = np.arange(N) * H
    q = np.tile(RobotConfig().q_start, (N, 1))
    lam = np.zeros(N)
    lam[10] = 40.0
    return Plan(t=t, tau=np.zeros((N, 5)), q=q, v=np.zeros((N, 5)), q_obj=np.zeros((N, 3)),
                v_obj=np.zeros((N, 3)), lam=lam, friction=np.zeros(N), phi=np.full(N, 0.01),
                psi=np.zeros(N), joint_names=NAMES, object_coordinates=("x", "y", "yaw"),
                status="solved", signals={"block_x": np.zeros(N), "block_y": np.full(N, -0.665)},
                target=(0.0, -1.265), window=0.1,
                task={"block": {"mass": 1.4, "mu_s": 0.13, "yaw": 0.0}})


def _execute(path: Path, plan_bytes: bytes, proto: bytes, slide: bool, seed: int) -> None:
    """One repetition: a 2 N·s strike at 0.5 s along −y, the block then sliding at μ_k."""
    rng = np.random.default_rng(seed)
    q0 = np.array(RobotConfig().q_start)
    t_base = 5_000_000_000
    ns = lambda t: t_base + int(round(t * 1e9))                        # noqa: E731
    stop = V0 / (MU_K * GRAVITY)
    with Recorder(path, time_ns=lambda: t_base) as rec:
        rec.add_metadata("run", {"protocol": "exp2", "step": "execute", "repetition": "1",
                                 "k": "1.0", "rig": "sim"})
        rec.add_attachment("protocol.yaml", "application/yaml", proto, t_base)
        rec.add_attachment("plan.json", "application/json", plan_bytes, t_base)
        rec.log_event("trajectory_start", "go", ns(0.0))
        for i in range(0, 1500):
            t = i * 1e-3
            rec.log_reference(NAMES, q0, np.zeros(5), [50] * 5, [1] * 5, np.zeros(5), ns(t))
            rec.log_joint_states(NAMES, q0, np.zeros(5), np.zeros(5), ns(t))
            f = 100.0 * math.sin(math.pi * (t - T_HIT) / 0.02) if T_HIT <= t <= T_HIT + 0.02 \
                else 0.0
            rec.log_wrench(ns(t), [0.0, -f + rng.normal(0, 0.5), rng.normal(0, 0.5), 0, 0, 0])
            if i % 10 == 0:
                tau = min(max(t - T_HIT - 0.02, 0.0), stop) if slide else 0.0
                y = -0.665 - (V0 * tau - 0.5 * MU_K * GRAVITY * tau ** 2)
                rec.log("/block/pose", {"timestamp": {"sec": 0, "nsec": 0}, "x": 0.0,
                                        "y": y + rng.normal(0, 1e-4), "yaw": 0.0}, ns(t))
        rec.log_event("trajectory_end", "done", ns(1.0))


def _run_dir(root: Path, slide: bool) -> Path:
    d = root / ("20250101T000000Z-exp2" + ("" if slide else "-still"))
    d.mkdir(parents=True)
    pb = plan_file.dumps(_plan()).encode()
    proto = (REPO / "protocols" / "exp2.yaml").read_bytes()
    for rep in (1, 2, 3):
        _execute(d / f"execute_rep{rep:02d}.mcap", pb, proto, slide, rep)
    (d / "calibration.yaml").write_text("block_mass: 1.4\nmu_s: 0.13\nsource: thesis\n")
    return d


def _lab(*args, cwd):
    return subprocess.run([sys.executable, "-m", "lab.cli", "identify", *map(str, args)],
                          cwd=cwd, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("identify")
    return _run_dir(root, True), _run_dir(root, False), root


def test_cli_bad_input_exits_2_naming_the_path(runs, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "execute_rep01.mcap").write_bytes(b"not an mcap at all")
    for bad in (tmp_path / "missing", empty, junk):
        r = _lab(bad, "--json", "--write", "--out", tmp_path / "out", cwd=REPO)
        assert r.returncode == 2, r.stderr
        assert str(bad) in r.stderr and "Traceback" not in r.stderr
        assert r.stdout == ""
    assert not (tmp_path / "out").exists()                    # nothing written before it


def test_cli_identifies_mu_k_and_writes_two_versions(runs, tmp_path):
    slide, _, _ = runs
    out = tmp_path / "cal"
    docs = []
    for _ in range(2):
        r = _lab(slide, "--json", "--write", "--out", out, cwd=REPO)
        assert r.returncode == 0, r.stderr
        docs.append(json.loads(r.stdout))
    mu = docs[0]["parameters"]["mu_k"]
    assert mu["ci95"][0] <= MU_K <= mu["ci95"][1] and mu["unit"] == "1"
    assert "latency_s" in docs[0]["not_identified"]            # constant references
    written = [Path(d["calibration_written"]) for d in docs]
    assert written[0] != written[1] and all(p.is_file() for p in written)
    assert sorted(out.glob("*.yaml")) == sorted(written)
    cal = yaml.safe_load(written[0].read_text())
    assert cal["mu_k"] == pytest.approx(mu["value"]) and cal["block_mass"] == 1.4
    # not identified here: kept (0.13), but never below the identified μ_k (μ_k ≤ μ_s)
    assert cal["mu_s"] == max(0.13, cal["mu_k"])
    assert "runs:" in written[0].read_text() and str(slide) in written[0].read_text()
    assert docs[0]["figures"] and all(Path(p).is_file() for p in docs[0]["figures"])


def test_cli_too_little_data_exits_1_and_writes_nothing(runs, tmp_path):
    _, still, _ = runs
    r = _lab(still, "--json", "--write", "--out", tmp_path / "cal", cwd=REPO)
    assert r.returncode == 1, r.stderr
    doc = json.loads(r.stdout)
    assert "mu_k" in doc["not_identified"] and doc["calibration_written"] is None
    assert not list((tmp_path / "cal").glob("*.yaml")) if (tmp_path / "cal").exists() else True


def test_write_never_overwrites_even_at_the_same_instant(runs, tmp_path):
    from lab.identify import calibration_out
    from lab.identify.identify_runs import Identification
    ident = Identification(runs=[], protocol="exp2", started_from={"block_mass": 1.4,
                                                                   "mu_s": 0.13})
    ident.add(Estimate("mu_k", 0.3, (0.29, 0.31), "1", 0.01))
    when = datetime(2025, 1, 1, tzinfo=timezone.utc)
    a = calibration_out.write(ident, tmp_path, when)
    b = calibration_out.write(ident, tmp_path, when)
    assert a != b and yaml.safe_load(a.read_text()) == yaml.safe_load(b.read_text())
