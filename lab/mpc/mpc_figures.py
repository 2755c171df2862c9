"""The thesis's NMPC comparison as one figure (Figs 5.16–5.18) from closed-loop runs (lab.mpc.mpc).

Panels: (a) online solver outcome per sampling instant (accepted / not converged / deadline
missed), (b) a joint's measured position against the reference in force (the NMPC's prediction
or the open-loop plan), (c) the PD share of the input torque, (d) the tool–object normal force,
(e) the object's path.  One line per mode.
"""
from __future__ import annotations

import numpy as np


def comparison(outcomes: dict, joint: int = 1):
    """``outcomes``: mode name → :class:`lab.mpc.mpc.MpcOutcome`; returns a matplotlib Figure."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 13))          # no pyplot: no global backend, nothing kept open
    FigureCanvasAgg(fig)
    ax = fig.subplots(5, 1, sharex=False)
    for mode, out in outcomes.items():
        if out.steps:
            t = [s["t"] for s in out.steps]
            code = [0 if s["accepted"] else 2 if s["deadline_miss"] else 1 for s in out.steps]
            ax[0].step(t, code, where="post", label=mode)
        ax[1].plot(out.t, out.q[:, joint], label=f"{mode}: measured")
        ax[1].plot(out.t, out.q_ref[:, joint], "--", label=f"{mode}: reference")
        ax[2].plot(out.t, np.linalg.norm(out.tau_pd, axis=1), label=mode)
        ax[3].plot(out.t, out.normal_force, label=mode)
        if len(out.object_pose):
            ax[4].plot(out.object_pose[:, 0], out.object_pose[:, 1], label=mode)
            ax[4].plot(*out.target[:2], "k+", ms=12)
    ax[0].set_yticks([0, 1, 2], ["accepted", "not converged", "deadline miss"])
    ax[0].set_xlabel("t [s]"), ax[0].set_title("(a) online solve per sampling instant")
    ax[1].set_ylabel(f"q{joint + 1} [rad]"), ax[1].set_title("(b) joint position vs reference")
    ax[2].set_ylabel("‖τ_PD‖ [N·m]"), ax[2].set_title("(c) PD share of the input torque")
    ax[3].set_ylabel("F_n [N]"), ax[3].set_title("(d) tool–object normal force")
    ax[4].set_xlabel("x [m]"), ax[4].set_ylabel("y [m]"), ax[4].set_title("(e) object path")
    ax[4].set_aspect("equal", adjustable="datalim")
    for a in ax[1:4]:
        a.set_xlabel("t [s]")
    for a in ax:
        a.legend(fontsize=7)
    fig.tight_layout()
    return fig
