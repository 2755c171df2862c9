"""The emulated rig's F/T sensor (drivers.ft_side): one sample per step of the plant, of the
wrench the plant measured, with the link impaired through the adapter's requests."""
from __future__ import annotations

import numpy as np
import pytest

from drivers.ati_netft import NetFT
from drivers.ft_side import FtSide
from drivers.rdt_protocol import FTCalibration

CAL = FTCalibration(1e6, 1e6)


class _Plant:
    def __init__(self):
        self.w = np.zeros(6)

    def tool_wrench(self):
        return self.w


@pytest.fixture
def side():
    plant = _Plant()
    ft = FtSide(plant, {"noise_std": 0.0, "seed": 3})
    client = NetFT(*ft.address, calibration=CAL)
    client.start()
    assert ft.ati.wait_streaming(True, timeout=5.0)
    yield plant, ft, client
    client.stop()
    ft.close()


def test_each_step_is_one_sample_of_the_plants_wrench(side):
    plant, ft, client = side
    sent = []
    for k in range(200):
        plant.w = np.array([0.01 * k, -2.0, 9.81, 0.1, 0.0, -0.003 * k])
        sent.append(plant.w.copy())
        ft.sample()
    assert client.wait_for_samples(200, timeout=10.0)
    got = client.read_samples()
    first = got[0].rdt_sequence
    assert [s.rdt_sequence for s in got] == list(range(first, first + 200))
    np.testing.assert_allclose([s.wrench for s in got], sent, atol=1e-6)   # counts: 1e-6 N
    st = ft.stats()
    assert st["samples"] == 200 and st["sent"] == 200 and st["dropped"] == 0


def test_the_link_is_impaired_through_the_adapters_requests(side):
    _, ft, client = side
    assert ft.control({"what": "set_link", "loss": 1.0}) == {
        "loss": 1.0, "delay_s": 0.0, "jitter_s": 0.0}
    for _ in range(100):
        ft.sample()
    ft.control({"what": "set_link", "loss": 0.0})
    ft.control({"what": "drop_next", "k": 3})
    for _ in range(10):
        ft.sample()
    st = ft.control({"what": "stats"})
    assert st["dropped"] == 103 and st["sent"] == 7 and st["samples"] == 110
    assert client.wait_for_samples(7, timeout=10.0)
    got = client.read_samples()          # the last 7: after the 100 lost and the 3 dropped
    assert len(got) == 7 and got[-1].rdt_sequence - got[0].rdt_sequence == 6
    with pytest.raises(ValueError, match="loss"):
        ft.control({"what": "set_link", "loss": 3.0})
    with pytest.raises(ValueError, match="unknown F/T request"):
        ft.control({"what": "nonsense"})
