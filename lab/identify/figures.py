"""One residual figure per fit (matplotlib, Agg): the fit's residuals against time (or against
the repetition / contact number), with the value and interval in the title.  The per-joint
fits of one joint share one figure (they share one fit)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from calibration.identify_fits import Estimate


def _groups(estimates: list[Estimate]) -> dict[str, list[Estimate]]:
    out: dict[str, list[Estimate]] = {}
    for e in estimates:
        key = e.name.split(".", 1)[1] if "." in e.name else e.name    # joint fits by joint
        out.setdefault(f"joint_{key}" if "." in e.name else key, []).append(e)
    return out


def write(estimates: list[Estimate], out_dir: str | Path, prefix: str = "identify") -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for key, es in _groups(estimates).items():
        e = es[0]
        if not len(e.residual):
            continue
        fig, ax = plt.subplots(figsize=(7, 3.2))
        t, r = np.asarray(e.residual_t), np.asarray(e.residual)
        if len(r) > 20000:                       # a plot of 20 000 points shows the same
            pick = np.linspace(0, len(r) - 1, 20000).astype(int)
            t, r = t[pick], r[pick]
        ax.plot(t, r, ".", ms=2 if len(r) > 200 else 5)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlabel("time [s]" if len(e.residual) > 20 else "contact / repetition")
        ax.set_ylabel(f"residual [{e.residual_unit}]")
        ax.set_title("; ".join(f"{x.name} = {x.value:.4g} [{x.ci95[0]:.4g}, {x.ci95[1]:.4g}]"
                               for x in es) + f"  (rms {e.residual_rms:.3g})", fontsize=7)
        fig.tight_layout()
        path = out_dir / f"{prefix}-{key.replace('/', '_')}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)
    return paths
