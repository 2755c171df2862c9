"""Fig 6.18 per iteration of the identify → re-plan loop (lab.procedure.iterate): the signed
error along the push of every repetition, model-based loop beside the run-to-run baseline, one
panel per iteration, and the parameters each iteration's plan used underneath."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def figure(doc: dict, path: Path) -> Path:
    its = doc["iterations"]
    fig, axes = plt.subplots(2, len(its), figsize=(3.6 * len(its), 6.0), squeeze=False,
                             gridspec_kw={"height_ratios": [3, 1.4]}, sharey="row")
    window = float(doc["window"])
    for col, it in enumerate(its):
        ax = axes[0, col]
        model = np.asarray(it["along_m"], float) * 100
        base = np.asarray((it.get("baseline") or {}).get("along_m", []), float) * 100
        x = np.arange(1, len(model) + 1)
        ax.bar(x - 0.2, model, 0.4, label="identify + re-plan", color="tab:blue")
        if base.size and it["iteration"] > 0:
            ax.bar(np.arange(1, len(base) + 1) + 0.2, base, 0.4, label="run-to-run shift",
                   color="tab:orange")
        for y in (-window * 100, window * 100):
            ax.axhline(y, color="0.5", ls="--", lw=0.8)
        ax.axhline(0, color="k", lw=0.8)
        e = it["error_m"]["mean"]
        ax.set_title(f"iteration {it['iteration']}: {it['inside']}/{it['repetitions']} inside"
                     + ("" if e is None else f", {e * 100:.1f} cm"), fontsize=9)
        ax.set_xlabel("repetition")
        if col == 0:
            ax.set_ylabel("error along the push [cm]\n(negative: short)")
        if col == len(its) - 1:
            ax.legend(fontsize=7, loc="lower right")
        _parameters(axes[1, col], it)
    fig.suptitle(f"{doc['protocol']}: final error per repetition and iteration"
                 + (f" (reality {Path(doc['reality']).stem})" if doc.get("reality") else ""),
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def _parameters(ax, it: dict) -> None:
    ax.axis("off")
    ident = it.get("identified") or {}
    first = ("mu_k", "mu_s", "latency_s", "impulse_ratio", "eps_n")   # what decides the landing
    order = sorted(ident, key=lambda k: (first.index(k) if k in first else len(first), k))
    lines = [f"{k}: {_fmt(ident[k].get('value') if isinstance(ident[k], dict) else ident[k])}"
             for k in order][:8]
    ax.text(0, 1, "identified before this plan:\n" + "\n".join(lines) if lines
            else "the protocol's calibration", va="top", fontsize=7, family="monospace",
            transform=ax.transAxes)


def _fmt(v) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    try:
        return f"{float(v):.4g}"
    except (TypeError, ValueError):
        return str(v)
