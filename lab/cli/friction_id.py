"""`lab friction-id`: identify μ_s block–table by pull tests (§6.1), from the operator's
readings or the simulated pull test."""
from __future__ import annotations

import math
import sys
from dataclasses import fields
from pathlib import Path

from lab.cli.args import EXIT_BAD_INPUT, _eprint, _out_path
from planners.constants import GRAVITY
from planners.schema import ConfigError


def cmd_friction_id(args) -> int:
    import numpy as np

    from calibration import friction
    from calibration import wizard

    _check_friction_args(args)
    pull = None
    if args.rig == "sim":
        from calibration.sim_pull import PullTest
        test = PullTest(mu_s=args.sim_mu, mass=args.mass or 1.4)
        rng = np.random.default_rng(args.seed)
        pull = lambda: test.run(rng)                           # noqa: E731
        args.mass = args.mass or 1.4
    try:
        cal = wizard.run(sys.stdin, sys.stderr if args.reading or pull else sys.stdout,
                         mass=args.mass, unit=args.unit, readings=args.reading or None, pull=pull,
                         pulls=args.pulls, min_pulls=args.min_pulls,
                         max_relative_std=args.max_spread, note=args.note,
                         source="sim" if pull else "wizard")
    except wizard.WizardAbort as exc:
        _eprint(f"error: {exc}; nothing written")
        return EXIT_BAD_INPUT
    path = friction.save(cal, args.out)
    print(f"wrote {path}: μ_s = {cal.mu_s:.4f}")
    return 0


def _check_friction_args(args) -> None:
    """`lab friction-id` flags, checked before the first question (exit 2)."""

    def bad(flag, message):
        raise ConfigError("lab friction-id", flag, message)
    for flag, value, hi in (("--mass", args.mass, 1000.0), ("--sim-mu", args.sim_mu, 5.0),
                            ("--max-spread", args.max_spread, 10.0)):
        if value is not None and not (math.isfinite(value) and 0 < value <= hi):
            bad(flag, f"{value!r}: expected a number above 0 and at most {hi:g}")
    from calibration.friction import FrictionCalibration, to_newton
    mu_max = next(f.metadata["hi"] for f in fields(FrictionCalibration) if f.name == "mu_s")
    readings = args.reading or ()
    if len(readings) > 1000:
        bad("--reading", f"{len(readings)} readings: at most 1000 (as --pulls)")
    # μ_s = F_s / (m g) must be one a calibration file holds (≤ 5); with the mass still to be
    # asked, the heaviest block a calibration holds (1000 kg) bounds the reading
    mass = args.mass or 1000.0
    for value in readings:
        if not (math.isfinite(value) and value > 0):
            bad("--reading", f"{value!r}: a breakaway reading is a positive number")
        mu = to_newton(value, args.unit) / (mass * GRAVITY)
        if mu > mu_max:
            bad("--reading", f"{value:g} {args.unit} of a {mass:g} kg block is μ_s = {mu:.3g}: "
                f"a calibration holds μ_s ≤ {mu_max:g}")
    for flag, value in (("--pulls", args.pulls), ("--min-pulls", args.min_pulls)):
        if not 1 <= value <= 1000:
            bad(flag, f"{value}: expected a whole number from 1 to 1000")
    _out_path(Path(args.out), "friction-id", "--out")
