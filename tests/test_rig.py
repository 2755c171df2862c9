"""The simulated rig: the same plan through emulated CAN drives and F/T as in the direct sim."""
import numpy as np
import pytest

from lab.control.tracking import track
from lab.report import metrics
from lab.rig.rig import SimRig
from planners.objects.block import push_normal
from lab.sim.objects.block import BlockSpec
from lab.sim.sim import simulate

pytestmark = pytest.mark.slow


def test_exp2_through_emulated_rig_matches_direct_pybullet(solved_plans):
    proto, problem, plan = solved_plans["exp2"]
    direct = simulate(plan, proto.robot, proto.task, proto.controller, proto.sim)

    rig = SimRig(proto.robot, problem.robot, BlockSpec.from_task(proto.task), proto.rig,
                 proto.sim, proto.controller.rate_hz)
    try:
        rig.start()
        q0, v0 = rig.read()
        np.testing.assert_allclose(q0, plan.q[0], atol=rig.bus.drives[0].model.p_step)
        rig.arm()
        run = track(rig, plan, proto.controller, problem.robot.tau_max,
                    push_normal(proto.task.block.yaw), extra_s=0.5,
                    until=rig.rest_check(proto.sim.rest_speed, proto.sim.rest_time),
                    timeout_s=proto.sim.max_settle_s)
        force = run.force
        final = rig.world.block_pose()
        delivered = rig.world.impulse              # what pybullet's tool contact delivered
        stats = rig.bus_stats()
    finally:
        rig.close()
    # the block ends within 1.5 cm of where the direct pybullet run leaves it (MIT-encoded
    # references and torques, drive-side PD): 1.7 mm for the two-contact plan of the first
    # planner, 11.4 mm for the three-contact plan (stages 10, 12, 16) of the parameterised NLP
    assert np.linalg.norm(final[:2] - direct.final_object_pose[:2]) <= 0.015
    # the emulated F/T sensor over UDP (σ = 0.5 N noise, tared on one sample) measured the
    # impulse the simulated contact delivered, over the contact windows (lab.report.metrics: a plain
    # sum over the whole run also integrates the tare's offset, 0.11 N here), and that push is
    # the direct run's
    t = np.arange(1, len(force) + 1) / proto.controller.rate_hz
    measured = metrics.contact(t, force, metrics.first_contact_s(plan))["impulse_measured_Ns"]
    print(f"F/T {measured:.4f} N·s, delivered {delivered:.4f}, direct {direct.impulse_sim_Ns:.4f}")
    assert measured == pytest.approx(delivered, rel=0.05)
    assert delivered == pytest.approx(direct.impulse_sim_Ns, rel=0.1)
    assert sorted(stats) == ["can0", "can1"]            # exp2's two channels, both ran the motion
    assert len({s["cycles"] for s in stats.values()}) == 1 and stats["can0"]["cycles"] > 100
    assert all(set(s["missed_replies"].values()) == {0} for s in stats.values())
    print(f"rig vs direct: {np.linalg.norm(final[:2] - direct.final_object_pose[:2]) * 1e3:.2f} mm")
