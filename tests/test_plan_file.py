"""Plan file round trip and validation; sampling (4.14–4.15) and dynamic time scaling (6.6)."""
import json

import numpy as np
import pytest

from planners import plan as plan_file
from planners.plan import Plan, PlanError


def _toy_plan(N=5, nr=2):
    t = np.linspace(0.0, 0.4, N)
    rng = np.random.default_rng(0)
    return Plan(t=t, tau=rng.normal(size=(N, nr)), q=rng.normal(size=(N, nr)),
                v=rng.normal(size=(N, nr)), q_obj=np.zeros((N, 3)), v_obj=np.zeros((N, 3)),
                lam=np.array([0.0, 0.0, 10.0, 0.0, 0.0][:N]), friction=np.zeros(N),
                phi=np.ones(N), psi=np.zeros(N), joint_names=("a", "b"),
                object_coordinates=("x", "y", "yaw"), status="solved",
                signals={"block_x": np.zeros(N), "block_y": np.linspace(0, -0.5, N),
                         "gamma": np.ones(N)},
                target=(0.0, -0.5), window=0.1)


def test_round_trip(tmp_path):
    p = _toy_plan()
    path = plan_file.save(p, tmp_path / "p.plan.json")
    q = plan_file.load(path, require_usable=True)
    for name in ("t", "tau", "q", "v", "lam", "phi"):
        np.testing.assert_array_equal(getattr(q, name), getattr(p, name))
    assert q.contact_stages == [2]
    assert q.within_target and q.usable
    doc = json.loads(path.read_text())
    assert doc["summary"]["contact_stages"] == [2] and doc["usable"] is True


def test_loader_refuses_bad_files(tmp_path):
    p = _toy_plan()
    p.status = "infeasible"
    path = plan_file.save(p, tmp_path / "bad.plan.json")
    with pytest.raises(PlanError, match="must not be run"):
        plan_file.load(path, require_usable=True)
    doc = json.loads(path.read_text())
    doc["arrays"]["q"] = doc["arrays"]["q"][:-1]
    path.write_text(json.dumps(doc))
    with pytest.raises(PlanError, match=r"arrays\.q"):
        plan_file.load(path)
    doc["arrays"]["q"] = [[float("nan"), 0.0]] * 5
    path.write_text(json.dumps(doc))
    with pytest.raises(PlanError, match="NaN"):
        plan_file.load(path)
    path.write_text("{}")
    with pytest.raises(PlanError, match="format"):
        plan_file.load(path)


def test_reference_zoh_torque_and_linear_states():
    p = _toy_plan()
    h = p.h
    r = plan_file.reference(p, 1.25 * h)            # inside interval 1
    np.testing.assert_array_equal(r.tau, p.tau[1])     # (4.14)
    np.testing.assert_allclose(r.q, p.q[1] + 0.25 * (p.q[2] - p.q[1]))   # (4.15)
    np.testing.assert_allclose(r.v, p.v[1] + 0.25 * (p.v[2] - p.v[1]))
    late = plan_file.reference(p, 10.0)                 # held after the horizon
    np.testing.assert_array_equal(late.q, p.q[-1])


def test_time_scaling_6_6():
    p = _toy_plan()
    g = lambda q: 3.0 * np.sin(q)                      # any gravity map
    k = 2.0
    s = plan_file.time_scaled(p, k, g)
    np.testing.assert_allclose(s.t, k * p.t)
    np.testing.assert_array_equal(s.q, p.q)
    np.testing.assert_allclose(s.v, p.v / k)
    gq = np.array([g(q) for q in p.q])
    np.testing.assert_allclose(s.tau, gq + (p.tau - gq) / k ** 2)
    assert s.time_scale == k
    one = plan_file.time_scaled(p, 1.0, g)
    np.testing.assert_allclose(one.tau, p.tau)
    with pytest.raises(ValueError):
        plan_file.time_scaled(p, 0.0, g)
