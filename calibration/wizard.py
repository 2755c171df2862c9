"""`lab friction-id`: the operator's side of §6.1 steps 1–5, as a console dialogue.

It asks for the block mass, then for breakaway readings one pull at a time, shows μ_s of each
pull with the running mean and standard deviation, asks for more pulls while the spread is
large, and returns the calibration.  Readings can also come from flags (non-interactive) or
from a simulated pull test (``--rig sim``).
"""
from __future__ import annotations

from typing import Callable, Iterable, TextIO

from calibration.friction import FrictionCalibration, PullSeries, to_newton


class WizardAbort(RuntimeError):
    pass


def _ask(prompt: str, inp: TextIO, out: TextIO) -> str:
    out.write(prompt)
    out.flush()
    line = inp.readline()
    if line == "":
        raise WizardAbort("input ended before the identification was complete")
    return line.strip()


def _ask_float(prompt: str, inp, out, allow_empty: bool = False) -> float | None:
    while True:
        text = _ask(prompt, inp, out)
        if text == "" and allow_empty:
            return None
        try:
            value = float(text.replace(",", "."))
            if 0 < value < float("inf"):              # nan and inf are not readings
                return value
        except ValueError:
            pass
        out.write(f"  '{text}' is not a positive number, try again\n")


def _spread(series: PullSeries) -> str:
    return "unknown" if series.std is None else f"{series.std / series.mean:.0%} of the mean"


def run(inp: TextIO, out: TextIO, *, mass: float | None = None, unit: str = "kg",
        readings: Iterable[float] | None = None, pull: Callable[[], float] | None = None,
        pulls: int = 5, min_pulls: int = 3, max_relative_std: float = 0.10,
        max_pulls: int = 30, note: str | None = None, source: str = "wizard"
        ) -> FrictionCalibration:
    """Collect pulls until at least ``min_pulls`` with std ≤ ``max_relative_std``·mean
    (interactively: until the operator stops and the spread is acceptable).

    With ``readings`` (in ``unit``) or ``pull`` (a function returning a force in N) nothing is
    asked for the pulls; ``pulls`` is how many a scripted source gives at first.
    """
    out.write("Static friction identification (thesis §6.1)\n")
    if mass is None:
        mass = _ask_float("Block mass [kg]: ", inp, out)
    series = PullSeries(mass)
    scripted = list(readings) if readings is not None else None

    def report(force):
        mu = series.add(force)
        std = series.std
        spread = "" if std is None else f" ± {std:.4f}"
        out.write(f"  pull {len(series.forces)}: F_s = {force:.3f} N, μ_s = {mu:.4f}; "
                  f"mean μ_s = {series.mean:.4f}{spread} over {len(series.forces)} pull(s)\n")

    if scripted is not None:                       # flags: take them as they are, warn only
        for value in scripted:
            report(to_newton(value, unit))
        if not series.spread_ok(max_relative_std, min_pulls):
            out.write(f"  warning: {len(series.forces)} pull(s) with spread "
                      f"{_spread(series)}; {min_pulls}+ pulls within {max_relative_std:.0%} "
                      "are recommended\n")
    elif pull is not None:                         # simulated pulls until the spread is small
        for _ in range(pulls):
            report(pull())
        while not series.spread_ok(max_relative_std, min_pulls) and len(series.forces) < max_pulls:
            report(pull())
    else:                                          # the operator stops with an empty line
        while len(series.forces) < max_pulls:
            value = _ask_float(f"Pull {len(series.forces) + 1}: breakaway reading [{unit}] "
                               "(empty line when done): ", inp, out, allow_empty=True)
            if value is not None:
                report(to_newton(value, unit))
                continue
            if len(series.forces) < min_pulls:
                out.write(f"  at least {min_pulls} pulls are needed\n")
            elif not series.spread_ok(max_relative_std, min_pulls):
                out.write(f"  the spread is large ({_spread(series)}, allowed "
                          f"{max_relative_std:.0%} of the mean): more pulls, please\n")
            else:
                break
    if note is None:
        note = _ask("Operator note (optional): ", inp, out) if scripted is None and pull is None else ""
    cal = series.calibration(source, note)
    out.write(f"μ_s = {cal.mu_s:.4f}" + (f" ± {cal.mu_s_std:.4f}" if cal.mu_s_std is not None else "")
              + f" from {len(cal.readings_N)} pulls on a {mass:g} kg block\n")
    return cal
