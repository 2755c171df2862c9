"""What plan files and plans of the block push looked like before cio-plan/2 (issue 10).

cio-plan/1 stored fixed stage arrays ``lam``, ``friction``, ``phi``, ``psi`` and took the final
object position from the signals ``block_x``, ``block_y``.  :func:`upgrade` rewrites such a
document into the cio-plan/2 layout (forces/extras by name in ``arrays``, gaps in ``signals``,
the outcome named by ``final_signals``), so planners.plan validates one layout only.
:func:`stage_arrays` does the same for a Plan built with the old keyword fields, and
:class:`LegacyFields` keeps the old attribute ``plan.friction`` readable.
"""
from __future__ import annotations

import numpy as np

FORMAT = "cio-plan/1"
#: the stage arrays a cio-plan/1 file must have
ARRAYS = ("t", "tau", "q", "v", "q_obj", "v_obj", "lam", "friction", "phi", "psi")
#: its force / extra arrays and its signals stored as arrays
FORCE, EXTRAS, SIGNALS = "lam", ("friction",), ("phi", "psi")
FINAL_SIGNALS, GAP_SIGNALS = ("block_x", "block_y"), ("phi",)


def upgrade(doc: dict, src: str, error) -> dict:
    """A cio-plan/1 document in the cio-plan/2 layout (a new dict; ``doc`` is not changed).
    A missing legacy array raises ``error(src, "arrays.<name>", "missing")``."""
    doc = dict(doc)
    arrays, signals = doc.get("arrays"), doc.get("signals")
    if isinstance(arrays, dict):
        for name in ARRAYS:
            if name not in arrays:
                raise error(src, f"arrays.{name}", "missing")
        arrays = dict(arrays)
        if isinstance(signals, dict):
            signals = {**{n: arrays[n] for n in SIGNALS}, **signals}
        for n in SIGNALS:
            del arrays[n]
        doc["arrays"], doc["signals"] = arrays, signals
    doc.update(final_signals=list(FINAL_SIGNALS), force_name=FORCE,
               gap_signals=list(GAP_SIGNALS))
    return doc


def stage_arrays(fields: dict, arrays: dict, signals: dict, final_signals, gap_signals):
    """The old Plan keyword fields (lam, friction, phi, psi) into ``arrays``/``signals``;
    returns (arrays, signals, final_signals, gap_signals) with the old defaults filled in."""
    unknown = set(fields) - {FORCE, *EXTRAS, *SIGNALS}
    if unknown:
        raise TypeError(f"Plan() got unexpected keyword arguments {sorted(unknown)}")
    arrays, signals = dict(arrays), dict(signals)
    for name in (FORCE, *EXTRAS):
        if name in fields:
            arrays[name] = np.asarray(fields[name], float)
    for name in SIGNALS:
        if name in fields:
            signals[name] = np.asarray(fields[name], float)
    if fields:
        final_signals = tuple(final_signals) or FINAL_SIGNALS
        gap_signals = tuple(gap_signals) or GAP_SIGNALS
    return arrays, signals, final_signals, gap_signals


class LegacyFields:
    """``plan.friction``: the table friction force F_f of the block push [N] (zeros for a plan
    that stores none), as cio-plan/1 code read it."""

    @property
    def friction(self) -> np.ndarray:
        a = self.arrays.get("friction")
        return np.zeros(len(self.t)) if a is None else a
