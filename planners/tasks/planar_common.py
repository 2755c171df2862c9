"""What the two planar tasks (§4.2 finger, §4.4 leg) share with the issue-10 task interface.

Until the task-generic core lands, planners.ocp has no ``Goal`` and ``Layout`` takes no
``force_names``; these two shims give the same members either way (the integrator deletes the
fallbacks at merge).
"""
from __future__ import annotations

from dataclasses import dataclass

from planners.ocp import Layout

try:                                     # the core's dataclass, once it exists
    from planners.ocp import Goal        # type: ignore[attr-defined]
except ImportError:                      # pragma: no cover - until the core lands
    @dataclass(frozen=True)
    class Goal:                          # type: ignore[no-redef]
        """The task's outcome: final values of ``final_signals`` against ``target_params``
        within ± ``window_param`` on every component."""

        final_signals: tuple[str, ...]
        target_params: tuple[str, ...]
        window_param: str


def layout(nu: int, nq: int, nc: int, extra_names: tuple[str, ...],
           force_names: tuple[str, ...]) -> Layout:
    """Stage layout z_k = [q, q̇, τ, λ, extras] with each λ entry named."""
    try:
        return Layout(nu=nu, nq=nq, nv=nq, nc=nc, ne=len(extra_names), extra_names=extra_names,
                      force_names=force_names)
    except TypeError:                    # pragma: no cover - until the core lands
        return Layout(nu=nu, nq=nq, nv=nq, nc=nc, ne=len(extra_names), extra_names=extra_names)
