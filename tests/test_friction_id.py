"""The friction-identification wizard (§6.1): scripted operator, flags, and the simulated pull."""
import io
import statistics
import subprocess
import sys

import pytest
import yaml

from calibration import friction as F
from calibration import wizard
from planners.schema import ConfigError

G = 9.81


def test_scripted_operator_writes_expected_calibration(tmp_path, repo):
    out = tmp_path / "friction.yaml"
    # mass, three pulls in kg, stop, operator note
    stdin = "1.4\n0.19\n0.18\n0.185\n\nblock A, table 2\n"
    r = subprocess.run([sys.executable, "-m", "lab.cli", "friction-id", "--out", str(out)],
                       input=stdin, capture_output=True, text=True, cwd=repo, timeout=60)
    assert r.returncode == 0, r.stderr
    cal = yaml.safe_load(out.read_text())
    forces = [0.19 * G, 0.18 * G, 0.185 * G]
    mus = [f / (1.4 * G) for f in forces]
    assert cal["block_mass"] == 1.4
    assert cal["readings_N"] == pytest.approx(forces, abs=1e-6)
    assert cal["mu_s"] == pytest.approx(statistics.fmean(mus), abs=1e-6)
    assert cal["mu_s_std"] == pytest.approx(statistics.stdev(mus), abs=1e-6)
    assert cal["operator_note"] == "block A, table 2" and cal["source"] == "wizard"
    assert "mean μ_s" in r.stdout
    assert F.load(out).mu_s == pytest.approx(statistics.fmean(mus), abs=1e-6)


def test_large_spread_asks_for_more_pulls():
    # 3 pulls with a 20 % spread: stopping is refused until three close readings bring it to 13 %
    inp = io.StringIO("1.0\n0.10\n0.14\n0.10\n\n0.12\n0.12\n0.12\n\nnote\n")
    out = io.StringIO()
    cal = wizard.run(inp, out, max_relative_std=0.15, min_pulls=3)
    assert "more pulls" in out.getvalue()
    assert len(cal.readings_N) == 6
    assert cal.mu_s_std <= 0.15 * cal.mu_s


def test_input_ending_early_aborts_without_writing():
    with pytest.raises(wizard.WizardAbort):
        wizard.run(io.StringIO("1.4\n0.2\n"), io.StringIO())


def test_flags_in_newtons_non_interactive():
    cal = wizard.run(io.StringIO(""), io.StringIO(), mass=2.0, unit="N",
                     readings=[2.6, 2.5, 2.55], note="")
    assert cal.mu_s == pytest.approx(2.55 / (2.0 * G), rel=1e-5)


def test_sim_rig_pull_test_recovers_the_simulated_coefficient(tmp_path, repo):
    out = tmp_path / "sim.yaml"
    r = subprocess.run([sys.executable, "-m", "lab.cli", "friction-id", "--rig", "sim",
                        "--sim-mu", "0.25", "--out", str(out)],
                       capture_output=True, text=True, cwd=repo, timeout=120)
    assert r.returncode == 0, r.stderr
    cal = F.load(out)
    assert cal.source == "sim" and len(cal.readings_N) >= 3
    assert cal.mu_s == pytest.approx(0.25, rel=0.05)


def test_shipped_calibration_is_the_thesis_value(repo):
    cal = F.load(repo / "data" / "calibration" / "friction.yaml")
    assert cal.mu_s == 0.13 and cal.block_mass == 1.4 and cal.source == "thesis"


def test_bad_calibration_file_names_field(tmp_path):
    p = tmp_path / "f.yaml"
    p.write_text("block_mass: 1.4\nmu_s: -0.1\n")
    with pytest.raises(ConfigError, match="mu_s"):
        F.load(p)
    with pytest.raises(ConfigError, match="lab friction-id"):
        F.load(tmp_path / "missing.yaml")
