"""What a `lab sweep` computes: its mode, its points and rows, each row's seed and world.

A sweep is a list of *points* (the Cartesian product of the ``--vary`` fields given with
STEPS) times ``samples`` rows per point; row ``r`` is point ``r // samples``, sample
``r % samples``.  Everything a row needs is fixed here, before any cluster exists, so a row
is a pure function of (protocol, plan, seed, perturbation) and a resumed sweep recomputes
exactly the rows that are missing.

* ``predict`` — the plan fixed; the world of each row drawn from the execute step's
  randomisation (:class:`lab.protocol.config.Randomization`), a varied field instead uniform in
  [LO, HI] (or stepped with STEPS).
* ``grid`` — task fields varied with STEPS, each point re-planned (warm-started from a
  neighbour), each row simulated with the execute randomisation around the point.
* ``multistart`` — row r is a cold plan from seed r (one attempt), simulated as in grid.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass, replace

import numpy as np

from lab.protocol.config import Perturbation, Randomization
from planners.schema import ConfigError, to_dict

MODES = ("predict", "grid", "multistart")
DEFAULT_SAMPLES = {"predict": 100, "grid": 1, "multistart": 8}
#: what one submitted row holds until it is done, in this process and the Dask scheduler (its
#: task, the pickled protocol, task and perturbation, its future): 15.6 kB measured over
#: 20 000 rows of exp2 (multistart; predict and grid rows carry the same arguments)
ROW_BYTES = 16_000
#: the most rows of one sweep, per mode.  predict and grid: 100 000 rows hold ~1.6 GB (and take
#: ~70 s to submit), a tenth of a 16 GB workstation — 1e9 rows would ask for 16 TB;
#: 100 000 simulated rows put even the 1 % tails of an error distribution on 1 000 rows.
#: multistart: each row is a cold plan (10–60 s) that returns its plan to this process —
#: 1 000 of them are 3–17 h on two cores; more are a cluster's job, run in parts (--resume)
MAX_ROWS = {"predict": 100_000, "grid": 100_000, "multistart": 1_000}
#: the most points of a grid (the product of its STEPS): each point is a re-plan (10–60 s),
#: 1 000 of them are 3–17 h on two cores; a predict sweep's stepped points only multiply rows
MAX_POINTS = {"predict": MAX_ROWS["predict"], "grid": 1_000, "multistart": 1}

# field -> (lo, hi, meaning); bounds as in the protocol schema of what the field replaces
WORLD_FIELDS = {
    "mu_s": (0.0, 2.0, "block–table friction of the simulated world"),
    "mass": (0.01, 100.0, "block mass of the simulated world [kg]"),
    "offset_x": (-0.5, 0.5, "block placement error across the push [m]"),
    "offset_y": (-0.5, 0.5, "block placement error along y of {I} [m]"),
    "yaw_offset": (-math.pi, math.pi, "block placement yaw error [rad]"),
    "force_noise": (0.0, 1000.0, "σ of the F/T sensor noise [N]"),
}
TASK_FIELDS = {
    "displacement": (0.0, 50.0, "task.displacement [m]"),
    "mu_s": (0.0, 2.0, "task.block.mu_s (planned and simulated)"),
    "mass": (0.01, 100.0, "task.block.mass [kg] (planned and simulated)"),
    "length": (0.01, 3.0, "task.block.size[0], along the push [m]"),
    "width": (0.01, 3.0, "task.block.size[1] [m]"),
    "height": (0.01, 3.0, "task.block.size[2] [m]"),
}
FIELDS = {"predict": WORLD_FIELDS, "grid": TASK_FIELDS, "multistart": {}}


@dataclass(frozen=True)
class Vary:
    field: str
    lo: float
    hi: float
    steps: int | None = None          # None: drawn uniformly per row (predict only)

    def values(self) -> np.ndarray:
        return np.linspace(self.lo, self.hi, self.steps)


def parse_vary(texts: list[str], mode: str) -> tuple[Vary, ...]:
    """``FIELD=LO:HI[:STEPS]`` items; ConfigError('--vary', FIELD, ...) on anything wrong."""
    allowed = FIELDS[mode]
    out: list[Vary] = []
    for text in texts:
        name, eq, rng = text.partition("=")
        name = name.strip()
        if not eq or not name:
            raise ConfigError("--vary", name or text, "expected FIELD=LO:HI[:STEPS]")
        if name not in allowed:
            raise ConfigError("--vary", name, f"not a field of mode {mode}; allowed: "
                              + (", ".join(allowed) or "none (multistart varies the seed)"))
        if any(v.field == name for v in out):
            raise ConfigError("--vary", name, "given twice")
        parts = rng.split(":")
        if len(parts) not in (2, 3):
            raise ConfigError("--vary", name, f"{rng!r}: expected LO:HI or LO:HI:STEPS")
        try:
            lo, hi = float(parts[0]), float(parts[1])
        except ValueError:
            raise ConfigError("--vary", name, f"{rng!r}: LO and HI must be numbers") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ConfigError("--vary", name, "LO and HI must be finite")
        if lo > hi:
            raise ConfigError("--vary", name, f"LO {lo:g} > HI {hi:g}")
        b_lo, b_hi, meaning = allowed[name]
        if lo < b_lo or hi > b_hi:
            raise ConfigError("--vary", name, f"{lo:g}:{hi:g} outside the allowed range "
                              f"{b_lo:g} … {b_hi:g} ({meaning})")
        steps = None
        if len(parts) == 3:
            try:
                steps = int(parts[2])
            except ValueError:
                raise ConfigError("--vary", name, f"STEPS {parts[2]!r} is not a whole "
                                  "number") from None
            if steps < 1:
                raise ConfigError("--vary", name, f"STEPS {steps} < 1")
            if steps > MAX_POINTS[mode]:
                raise ConfigError("--vary", name, f"STEPS {steps} > {MAX_POINTS[mode]}: at most "
                                  f"{MAX_POINTS[mode]} points in {mode} mode")
        elif mode == "grid":
            raise ConfigError("--vary", name, "grid mode needs LO:HI:STEPS (points to re-plan)")
        out.append(Vary(name, lo, hi, steps))
    points = math.prod(v.steps for v in out if v.steps is not None)
    if points > MAX_POINTS[mode]:
        raise ConfigError("--vary", "STEPS", f"{' × '.join(str(v.steps) for v in out if v.steps)}"
                          f" = {points} points; at most {MAX_POINTS[mode]} in {mode} mode"
                          + (" (each point is a re-plan of 10–60 s)" if mode == "grid" else ""))
    return tuple(out)


@dataclass(frozen=True)
class SweepSpec:
    mode: str
    samples: int
    vary: tuple[Vary, ...] = ()
    seed: int = 0                     # the protocol's seed: row seeds derive from it

    def __post_init__(self):
        """The sweep's size, before anything is made: rows = points × samples within
        MAX_ROWS (see there: the memory it holds), or ConfigError naming --samples."""
        rows, most = self.n_points * self.samples, MAX_ROWS[self.mode]
        if self.samples < 1 or rows > most:
            per = f" ({self.n_points} points × {self.samples})" if self.n_points > 1 else ""
            raise ConfigError("lab sweep", "--samples", f"{self.samples}: {rows} rows{per} "
                              f"would hold ~{_size(rows * ROW_BYTES)} of sweep state "
                              f"(~{ROW_BYTES // 1000} kB a row); at most {most} rows in "
                              f"{self.mode} mode" + (" (each a cold plan of 10–60 s)"
                                                     if self.mode == "multistart" else ""))

    @property
    def stepped(self) -> tuple[Vary, ...]:
        return tuple(v for v in self.vary if v.steps is not None)

    @property
    def n_points(self) -> int:
        """How many points: the product of the STEPS (counted, not listed)."""
        return math.prod(v.steps for v in self.stepped)

    def points(self) -> list[dict[str, float]]:
        """The stepped fields' values per point (one empty point if nothing is stepped)."""
        fields = self.stepped
        return [dict(zip([v.field for v in fields], map(float, combo)))
                for combo in itertools.product(*[v.values() for v in fields])]

    @property
    def rows(self) -> int:
        return self.n_points * self.samples

    def row_seed(self, row: int) -> int:
        """A seed per row, independent of how many rows there are."""
        return int(np.random.SeedSequence([self.seed, row]).generate_state(1)[0])

    def perturbation(self, row: int, spreads: Randomization, mu_s: float, mass: float,
                     point: dict[str, float]) -> Perturbation:
        """The world of ``row``: a draw from ``spreads`` around (μ_s, m) — what the execute
        step does — with the predict mode's varied fields replaced."""
        rng = np.random.default_rng(self.row_seed(row))
        p = spreads.sample(rng, mu_s, mass)
        if self.mode != "predict":
            return p
        values = {v.field: point.get(v.field, rng.uniform(v.lo, v.hi)) for v in self.vary}
        off = (values.get("offset_x", p.offset[0]), values.get("offset_y", p.offset[1]))
        return replace(p, mu_s=values.get("mu_s", p.mu_s), mass=values.get("mass", p.mass),
                       offset=(float(off[0]), float(off[1])),
                       yaw_offset=values.get("yaw_offset", p.yaw_offset),
                       force_noise=values.get("force_noise", p.force_noise))

    def to_dict(self) -> dict:
        return {"mode": self.mode, "samples": self.samples, "seed": self.seed,
                "vary": [to_dict(v) for v in self.vary], "rows": self.rows}


def _size(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if n < 1000 or unit == "PB":
            return f"{n:.3g} {unit}"
        n /= 1000


def point_task(task_cfg, point: dict[str, float]):
    """The task config of a grid point."""
    b = task_cfg.block
    size = list(b.size)
    for i, name in enumerate(("length", "width", "height")):
        size[i] = point.get(name, size[i])
    block = replace(b, mu_s=point.get("mu_s", b.mu_s), mass=point.get("mass", b.mass),
                    size=tuple(size))
    return replace(task_cfg, block=block,
                   displacement=point.get("displacement", task_cfg.displacement))


def execute_spreads(proto) -> Randomization:
    """The execute step's randomisation with the simulated sensor's noise: what one
    repetition of `lab run` on the sim rig draws."""
    execute = next((s.config for s in proto.steps if s.name == "execute"), None)
    spreads = execute.randomization if execute is not None else Randomization()
    return replace(spreads, force_noise=proto.sim.randomization.force_noise)


def definition_hash(doc: dict) -> str:
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]
