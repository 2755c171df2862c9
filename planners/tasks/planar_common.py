"""What the two planar tasks (§4.2 finger, §4.4 leg) share: the core's Goal and a stage layout
with each λ entry named."""
from __future__ import annotations

from planners.ocp import Goal, Layout

__all__ = ["Goal", "layout"]


def layout(nu: int, nq: int, nc: int, extra_names: tuple[str, ...],
           force_names: tuple[str, ...]) -> Layout:
    """Stage layout z_k = [q, q̇, τ, λ, extras] with each λ entry named."""
    return Layout(nu=nu, nq=nq, nv=nq, nc=nc, ne=len(extra_names), extra_names=extra_names,
                  force_names=force_names)
