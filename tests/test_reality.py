"""Realities (lab.sim.reality, issue 25): the files are checked like protocols, each effect does
what it says in pybullet or on a plant, the nominal reality changes nothing, and the planner
never sees a reality."""
from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest

from drivers.plant import IdealJointPlant
from drivers.real_drives import RealDrives
from lab.protocol import protocol as P
from lab.sim import reality as R
from lab.sim.objects.block import BlockSpec
from lab.sim.world import GRAVITY, World
from lab.sim.world_reality import friction
from planners.problem import build_robot
from planners.schema import ConfigError, parse

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def proto():
    return P.load(REPO / "protocols" / "exp3.yaml")


@pytest.fixture(scope="module")
def model(proto):
    return build_robot(proto.robot)


def reality(**sections) -> R.Reality:
    return parse(R.Reality, sections, "<test>")


def hold(world, plant, model, seconds, extra=None):
    """Gravity compensation and a stiff PD at the start pose (``extra`` added torques)."""
    q0 = np.array(world.robot_cfg.q_start)
    for _ in range(int(round(seconds / world.dt))):
        q, v, _ = world.joint_state()
        tau = model.gravity(q) + 50 * (q0 - q) - 5 * v
        plant.set_torques(tau if extra is None else tau + extra)
        plant.step()


# -- the files ------------------------------------------------------------------------------
@pytest.mark.parametrize("text, field", [
    ("floor: {mu_x: 0.1}\n", "floor.mu_x"),                      # unknown field
    ("floor: {mu_s_scale: 50}\n", "floor.mu_s_scale"),           # out of range
    ("floor: {mu_k_ratio: 1.2}\n", "floor.mu_k_ratio"),          # μ_k > μ_s
    ("drives: {latency_steps: 2.5}\n", "drives.latency_steps"),
    ("ft: {bias: [1, 2]}\n", "ft.bias"),
    ("- 1\n- 2\n", "<top>"),                                      # not a mapping
    ("sky: {}\n", "sky"),
])
def test_bad_reality_file_names_file_and_field(tmp_path, text, field):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        R.load(path)
    assert err.value.source == str(path) and err.value.field == field


def test_per_joint_lists_fit_the_protocols_joints(tmp_path, proto):
    path = tmp_path / "three.yaml"
    path.write_text("drives: {coulomb: [0.1, 0.2, 0.3]}\n")
    with pytest.raises(ConfigError) as err:
        R.with_override(proto, str(path))
    assert err.value.field == "drives.coulomb" and "(5)" in err.value.message


@pytest.mark.parametrize("command", ["run", "sim", "mpc", "sweep"])
def test_cli_refuses_a_bad_reality_before_any_folder(tmp_path, capsys, command):
    from lab.cli.parser import main
    bad = tmp_path / "bad.yaml"
    bad.write_text("floor: {mu_k_ratio: 1.5}\n")
    runs = tmp_path / "runs"
    extra = {"run": ["--runs-dir", str(runs)], "sweep": ["--mode", "predict", "--sweeps-dir", str(runs)],
             "sim": ["--out", str(runs / "sim")], "mpc": ["--mcap", str(runs / "m.mcap")]}
    code = main([command, str(REPO / "protocols" / "exp3.yaml"), "--reality", str(bad),
                 *extra[command]])
    err = capsys.readouterr().err
    assert code == 2 and str(bad) in err and "floor.mu_k_ratio" in err and "between 0 and 1" in err
    assert not runs.exists()


def test_protocol_field_sim_reality_is_relative_to_the_repo(proto):
    p = replace(proto, sim=replace(proto.sim, reality="protocols/realities/thesis_hardware.yaml"))
    r = R.of_protocol(p)
    assert r.path == str(REPO / "protocols" / "realities" / "thesis_hardware.yaml")
    assert not r.nominal and len(r.sha256) == 64
    # the flag wins over the field
    q = R.with_override(p, str(REPO / "protocols" / "realities" / "nominal.yaml"))
    assert R.of_protocol(q).nominal


# -- the floor --------------------------------------------------------------------------------
def test_stribeck_curve():
    f = R.Floor(mu_s_scale=1.0, mu_k_ratio=0.5, stribeck_speed=0.1)
    assert friction(0.2, f, 0.0) == 0.2
    assert friction(0.2, f, 0.1) == pytest.approx(0.1 + 0.1 / math.e)
    assert friction(0.2, f, 10.0) == pytest.approx(0.1)
    step = R.Floor(mu_k_ratio=0.5, stick_speed=1e-3)
    assert friction(0.2, step, 5e-4) == 0.2 and friction(0.2, step, 2e-3) == 0.1


@pytest.mark.parametrize("block_model", ["free", "planar"])
def test_sliding_block_decelerates_at_mu_k(proto, model, block_model):
    """v0 = 1 m/s: stops after v0²/(2 μ_k g) with μ_k = 0.5·1.2·μ_s, not μ_s's distance."""
    mu, v0 = 0.13, 1.0
    real = reality(floor={"mu_s_scale": 1.2, "mu_k_ratio": 0.5})
    spec = BlockSpec.from_task(proto.task, mu=mu)
    with World(proto.robot, spec, block_model=block_model, reality=real) as w:
        hold(w, w, model, 0.05)
        y0 = w.block_pose()[1]
        w.set_block_velocity((0.0, -v0))
        hold(w, w, model, 1.5)
        mu_k = 0.5 * 1.2 * mu
        assert y0 - w.block_pose()[1] == pytest.approx(v0 ** 2 / (2 * mu_k * GRAVITY), rel=0.02)
        assert w.block_speed() < 1e-3


def test_block_at_rest_sticks_at_mu_s(proto, model):
    """A pull between μ_k m g and μ_s m g does not move a block at rest; above μ_s it does."""
    real = reality(floor={"mu_k_ratio": 0.5})
    spec = BlockSpec.from_task(proto.task)
    for factor, moves in ((0.8, False), (1.3, True)):
        with World(proto.robot, spec, reality=real) as w:
            hold(w, w, model, 0.05)
            y0 = w.block_pose()[1]
            f = factor * spec.mu * spec.mass * GRAVITY
            for _ in range(200):
                pos = pb.getBasePositionAndOrientation(w.body, physicsClientId=w.client)[0]
                pb.applyExternalForce(w.body, -1, (0, -f, 0), pos, pb.WORLD_FRAME,
                                      physicsClientId=w.client)
                w.step()
            assert bool(y0 - w.block_pose()[1] > 1e-2) is moves


def test_tilted_table_pushes_the_block_downhill(proto, model):
    """Tilted by α = −0.1 rad about x: a = g (sin α cos α in magnitude − μ) along +y."""
    a = -0.1
    real = reality(table={"tilt": [a, 0.0]})
    spec = BlockSpec.from_task(proto.task, mu=0.05)
    with World(proto.robot, spec, reality=real) as w:
        y0, T = w.block_pose()[1], 0.3
        for _ in range(int(T / w.dt)):
            w.step()
        acc = GRAVITY * (abs(math.sin(a) * math.cos(a)) - 0.05)
        assert w.block_pose()[1] - y0 == pytest.approx(0.5 * acc * T * T, rel=0.03)
    with World(proto.robot, BlockSpec.from_task(proto.task), reality=real) as w:  # μ_s 0.13
        y0 = w.block_pose()[1]
        for _ in range(300):
            w.step()
        assert abs(w.block_pose()[1] - y0) < 1e-4


def test_object_mass_inertia_and_centre_of_mass(proto):
    real = reality(object={"mass_scale": 1.5, "mass_offset": 0.1, "inertia_scale": 2.0,
                           "com_offset": [0.0, 0.02, -0.03]})
    spec = BlockSpec.from_task(proto.task)
    with World(proto.robot, spec, reality=real) as w:
        info = pb.getDynamicsInfo(w.body, -1, physicsClientId=w.client)
        m = 1.5 * spec.mass + 0.1
        L, W, H = spec.size
        assert info[0] == pytest.approx(m)
        assert info[2][2] == pytest.approx(2.0 * m / 12 * (L * L + W * W))
        assert info[3] == pytest.approx((0.0, 0.02, -0.03))
        # the pose is still the body's: placed at the start, it reads the start
        assert w.block_pose()[:2] == pytest.approx(spec.centre, abs=1e-9)
        w.set_block_properties(mass=2.0)              # a repetition's mass: the reality's again
        assert pb.getDynamicsInfo(w.body, -1, physicsClientId=w.client)[0] == \
            pytest.approx(1.5 * 2.0 + 0.1)


def test_tool_friction_is_the_pair_coefficient(proto):
    """pybullet multiplies the two bodies' μ: the tool link carries μ_tool / μ_object."""
    real = reality(tool={"friction": 0.3})
    spec = BlockSpec.from_task(proto.task)
    with World(proto.robot, spec, reality=real) as w:
        w.step()
        tool = pb.getDynamicsInfo(w.robot, w.tool_link, physicsClientId=w.client)[1]
        block = pb.getDynamicsInfo(w.body, -1, physicsClientId=w.client)[1]
        assert tool * block == pytest.approx(0.3)


# -- the drives ---------------------------------------------------------------------------------
def test_torque_constant_error_scales_the_applied_torque():
    plant = IdealJointPlant(2, inertia=0.1, dt=1e-3)
    d = RealDrives(plant, torque_error=[-0.1, 0.2])
    d.set_torques(np.array([1.0, 1.0]))
    d.step()
    assert plant.v == pytest.approx(np.array([0.9, 1.2]) * 1e-3 / 0.1)
    assert d.joint_state()[2] == pytest.approx([1.0, 1.0])        # what the drive believes


def test_latency_delays_the_response_by_whole_steps():
    plant = IdealJointPlant(1, inertia=1.0, dt=1e-3)
    d = RealDrives(plant, latency_steps=3)
    moved = []
    for k in range(6):
        d.set_torques(np.array([1.0 if k == 0 else 0.0]))
        d.step()
        moved.append(float(plant.v[0]))
    assert moved[:3] == [0.0, 0.0, 0.0] and moved[3] == pytest.approx(1e-3) == moved[5]


def test_encoder_quantises_reported_positions():
    plant = IdealJointPlant(1, q0=np.array([0.12345]))
    d = RealDrives(plant, encoder_resolution=0.01)
    assert d.joint_state()[0][0] == pytest.approx(0.12)
    assert plant.joint_state()[0][0] == 0.12345


def test_viscous_and_explicit_coulomb_friction():
    plant = IdealJointPlant(1, inertia=1.0, dt=1e-3, v0=np.array([2.0]))
    d = RealDrives(plant, viscous=[0.5], coulomb=[0.3])
    d.set_torques(np.zeros(1))
    d.step()
    assert plant.v[0] == pytest.approx(2.0 - (0.5 * 2.0 + 0.3) * 1e-3)


def test_world_joint_friction_sticks_below_tau_c(proto, model):
    """J1 (vertical axis, no gravity): a torque below τ_c leaves it still, one above turns it."""
    for extra, moves in ((0.8, False), (1.5, True)):
        with World(proto.robot, BlockSpec.from_task(proto.task)) as w:
            d = RealDrives(w, coulomb=[1.0, 0, 0, 0, 0])
            q0 = w.joint_state()[0][0]
            # PD on J2..J5 only: J1 gets the extra torque alone
            for _ in range(200):
                q, v, _ = w.joint_state()
                tau = model.gravity(q) + 50 * (np.array(w.robot_cfg.q_start) - q) - 5 * v
                tau[0] = extra
                d.set_torques(tau)
                d.step()
            assert bool(abs(w.joint_state()[0][0] - q0) > 1e-3) is moves


# -- the F/T sensor ----------------------------------------------------------------------------
def test_ft_bias_scale_drift():
    real = reality(ft={"bias": [1, 2, 3, 0.1, 0.2, 0.3], "scale_error": 0.1,
                       "drift": [0.5, 0, 0, 0, 0, 0]})
    w = R.measured_wrench(np.array([10.0, 0, 0, 0, 0, 0]), real, 2.0)
    assert w == pytest.approx([1.1 * 10 + 1 + 0.5 * 2, 2, 3, 0.1, 0.2, 0.3])
    assert R.measured_wrench(np.ones(6), R.NOMINAL, 5.0) is not None


# -- nominal and the planner --------------------------------------------------------------------
def _strike(proto, model, real):
    """A cheap case: the block launched at 0.8 m/s next to the held arm; joint and block
    states every step."""
    states = []
    with World(proto.robot, BlockSpec.from_task(proto.task), reality=real) as w:
        plant = R.drives_plant(w, real or R.NOMINAL)
        hold(w, plant, model, 0.02)
        w.set_block_velocity((0.0, -0.8))
        for _ in range(300):
            hold(w, plant, model, w.dt)
            states.append(np.r_[plant.joint_state()[0], w.block_pose()])
    return np.array(states)


def test_nominal_reality_is_bit_identical(proto, model):
    nominal = R.load(REPO / "protocols" / "realities" / "nominal.yaml")
    assert nominal.nominal
    base = _strike(proto, model, None)
    assert np.array_equal(base, _strike(proto, model, nominal))
    other = reality(floor={"mu_k_ratio": 0.8}, drives={"encoder_resolution": 1e-3})
    assert not np.array_equal(base, _strike(proto, model, other))


def test_planner_never_reads_a_reality(proto, monkeypatch):
    """Nothing in planners/ names one, and the physics check inside planning tracks without
    it even when the protocol has sim.reality."""
    for path in (REPO / "planners").rglob("*.py"):
        assert "reality" not in path.read_text().lower(), path
    from lab.planning import plan_check
    from lab.sim import sim as S
    seen = {}

    def fake(plan, *args, **kw):
        seen.update(kw)
        raise RuntimeError("stop here")
    monkeypatch.setattr(S, "simulate", fake)
    p = replace(proto, sim=replace(proto.sim, reality="protocols/realities/thesis_hardware.yaml"))
    with pytest.raises(RuntimeError):
        plan_check.checker(p)(None)
    assert seen.get("reality") is None


def test_the_check_plays_the_planners_own_kinetic_friction_and_drives(proto, monkeypatch):
    """A plan made with an identified μ_k and drive model is checked in a world that has them
    (lab.sim.reality.of_model), never the lab's reality."""
    from lab.planning import plan_check
    from lab.sim import sim as S
    seen = {}

    def fake(plan, *args, **kw):
        seen.update(kw)
        raise RuntimeError("stop here")
    monkeypatch.setattr(S, "simulate", fake)
    t = proto.task
    drive = replace(t.drive, joint_coulomb=(0.3,) * 5, joint_viscous=(0.1,) * 5,
                    torque_scale=(0.97,) * 5)
    task = replace(t, block=replace(t.block, mu_s=0.15, mu_k=0.12), drive=drive)
    p = replace(proto, sim=replace(proto.sim, reality="protocols/realities/thesis_hardware.yaml"))
    with pytest.raises(RuntimeError):
        plan_check.checker(p, task)(None)
    world = seen["reality"]
    assert world.floor.mu_k_ratio == pytest.approx(0.8) and world.floor.mu_s_scale == 1.0
    assert world.drives.coulomb == (0.3,) * 5 and world.drives.viscous == (0.1,) * 5
    assert world.drives.torque_error == pytest.approx((-0.03,) * 5)
    assert not world.changes("tool") and not world.changes("object")     # not the lab's


def test_runner_records_the_reality(tmp_path, proto):
    """summary.json says which reality, the file is copied into the run folder, and the plan's
    parameters stay the calibration's."""
    from lab.procedure.runner import Runner
    p = R.with_override(proto, str(REPO / "protocols" / "realities" / "thesis_hardware.yaml"))
    runner = Runner(p, runs_dir=tmp_path, quiet=True)
    folder = runner.claim()
    try:
        doc = json.loads((folder / "summary.json").read_text())
        assert doc["reality"]["path"].endswith("thesis_hardware.yaml")
        assert (folder / "reality.yaml").read_bytes() == \
            (REPO / "protocols" / "realities" / "thesis_hardware.yaml").read_bytes()
        runner.step_friction(None)                       # the calibrated task the plan is of
        assert runner.task_cfg.block.mu_s == runner.calibration.mu_s
        assert runner.task_cfg.block.mass == proto.task.block.mass
    finally:
        runner._lock.release()


def test_command_latency_applies_each_command_late_with_the_law_on_the_current_state():
    """drives.latency_steps: the drive applies the command of d periods ago, its PD law (4.13)
    on the state of now (a command path's latency; what `lab identify` measures as latency)."""
    from drivers.emulators import DriveEmulator
    from drivers.mit_protocol import MINI_CHEETAH, MitCommand
    emu = DriveEmulator(1, MINI_CHEETAH, 0)
    emu.motor_mode = True
    emu.set_latency(2)
    out = []
    for k in range(5):
        emu.command = MitCommand(position=0.1 * (k + 1), kp=10.0, torque=float(k))
        out.append(emu.torque(0.05, 0.0))           # q = 0.05 now, every period
    # periods 0, 1: nothing due yet; then command k − 2 on the current q
    expect = [0.0, 0.0] + [10.0 * (0.1 * (k - 1) - 0.05) + (k - 2) for k in range(2, 5)]
    assert out == pytest.approx(expect)
    emu.set_latency(0)
    emu.command = MitCommand(position=0.3, kp=10.0)
    assert emu.torque(0.05, 0.0) == pytest.approx(2.5)


def test_drawn_realities_are_valid_files_inside_the_issues_ranges(tmp_path):
    import numpy as np
    import yaml

    from lab.sim import reality as R
    from lab.sim.reality_draws import RANGES, draw
    rng = np.random.default_rng(7)
    for i in range(20):
        path = tmp_path / f"d{i}.yaml"
        path.write_text(yaml.safe_dump(draw(rng, f"draw {i}")))
        r = R.load(path)
        assert RANGES["mu_k_ratio"][0] <= r.floor.mu_k_ratio <= RANGES["mu_k_ratio"][1]
        assert 0 <= r.tool.friction <= 0.3 and 0 <= r.tool.restitution <= 0.3
        assert 0.85 <= r.object.mass_scale <= 1.15 and 0 <= r.drives.latency_steps <= 3
        assert len(r.drives.coulomb) == 5 and max(r.drives.coulomb) <= 1.0
        assert all(-0.1 <= e <= 0.1 for e in r.drives.torque_error)
