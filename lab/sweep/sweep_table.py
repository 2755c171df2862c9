"""A sweep folder's table and what it says: rows in Parquet, the summary `lab sweep` prints.

Rows are Parquet part files while a sweep runs (each written whole or not at all) and one
``results.parquet`` after; a row id is read once even if a stop left it in both.  pandas and
pyarrow are imported when a table is read, so checking a folder stays light.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from lab.sweep import sweep_tasks as T

DEFINITION, RESULTS, SESSIONS, BEST_PLAN = ("sweep.json", "results.parquet", "sessions.jsonl",
                                            "best.plan.json")


def is_sweep_dir(path) -> bool:
    return (Path(path) / DEFINITION).is_file()


def definition(folder: Path) -> dict:
    return json.loads((Path(folder) / DEFINITION).read_text())


def sessions(folder: Path) -> list[dict]:
    f = Path(folder) / SESSIONS
    return [json.loads(line) for line in f.read_text().splitlines() if line.strip()] \
        if f.is_file() else []


@dataclass
class Session:
    """One `lab sweep` invocation on a folder."""

    folder: Path
    workers: int
    computed: int
    lost: int
    wall_s: float


class Table:
    """The rows of one sweep folder (see module doc)."""

    def __init__(self, folder: Path):
        self.folder, self.parts = folder, folder / "parts"
        self.schema = T.arrow_schema()
        self._n = 0
        self._session = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S%f")

    def _files(self) -> list[Path]:
        main = self.folder / RESULTS
        return ([main] if main.is_file() else []) + sorted(self.parts.glob("*.parquet"))

    def read(self):
        import pandas as pd
        import pyarrow.parquet as pq
        frames = [pq.read_table(f).to_pandas() for f in self._files()]
        if not frames:
            return self.schema.empty_table().to_pandas()
        df = pd.concat(frames, ignore_index=True)
        return df.drop_duplicates("row").sort_values("row").reset_index(drop=True)

    def done(self) -> set[int]:
        import pyarrow.parquet as pq
        return {int(r) for f in self._files() for r in pq.read_table(f, columns=["row"])["row"]
                .to_pylist()}

    def append(self, rows: list[T.Row]) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq
        if not rows:
            return
        self.parts.mkdir(exist_ok=True)
        self._n += 1
        path = self.parts / f"part-{self._session}-{self._n:05d}.parquet"
        tmp = path.with_suffix(".tmp")
        pq.write_table(pa.Table.from_pylist([T.row_dict(r) for r in rows], schema=self.schema),
                       tmp)
        os.replace(tmp, path)                          # a part is there whole or not at all

    def compact(self) -> Path:
        import pyarrow as pa
        import pyarrow.parquet as pq
        main = self.folder / RESULTS
        parts = sorted(self.parts.glob("*.parquet"))
        if parts or not main.is_file():
            tmp = main.with_suffix(".tmp")
            pq.write_table(pa.Table.from_pandas(self.read(), schema=self.schema,
                                                preserve_index=False), tmp)
            os.replace(tmp, main)
            for p in parts:
                p.unlink()
        return main


# ------------------------------------------------------------------------------ results
def _stats(x) -> dict:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not len(x):
        return {k: None for k in ("mean", "std", "p5", "p50", "p95")}
    p5, p50, p95 = np.percentile(x, [5, 50, 95])
    return {"mean": float(x.mean()), "std": float(x.std(ddof=1)) if len(x) > 1 else 0.0,
            "p5": float(p5), "p50": float(p50), "p95": float(p95)}


def summarize(folder: Path, session: Session | None = None) -> dict:
    """The JSON `lab sweep --json` prints: counts, the error distribution, window, plans."""
    d = definition(folder)
    df = Table(folder).read()
    samples = int(d["sweep"]["rows"])
    ok = df[df["status"] == "ok"]
    doc = {"mode": d["sweep"]["mode"], "protocol": d["protocol"],
           "samples": samples, "done": int(len(ok)), "failed": samples - int(len(ok)),
           "error_m": _stats(ok["error_m"]),
           "along_error_m": _stats(ok["along_error_m"]),
           "p_inside_window": float(ok["within_target"].mean()) if len(ok) else None,
           "p_upright": float(ok["upright"].mean()) if len(ok) else None,
           "impulse_ratio": _stats(ok["impulse_ratio"]),
           "max_tilt_rad": _stats(ok["max_tilt_rad"]),
           "table": str(folder / RESULTS), "sweep_dir": str(folder),
           "workers": session.workers if session else 0,
           "rows_computed": session.computed if session else 0,
           "wall_s": session.wall_s if session else 0.0}
    if doc["mode"] != "predict":
        planned = df.drop_duplicates("point") if doc["mode"] == "grid" else df
        solved = planned[planned["plan_status"] == "solved"]
        doc["plans"] = int(len(planned))
        doc["plan_success_rate"] = float(len(solved) / len(planned)) if len(planned) else None
        doc["objective"] = _stats(solved["plan_objective"])
        if (folder / BEST_PLAN).is_file():
            doc["best_plan"] = str(folder / BEST_PLAN)
    return doc
