"""Keeping the arm's other links clear of the object.

The plan's contact model (4.2) knows one contact, the tool's sphere on the block face; any other
link that reaches the block would push it where the plan did not.  This module holds

* :func:`link_capsules`: a few capsules per link, declared from the URDF's collision primitives
  (a sphere is a capsule of length 0, a cylinder the capsule around it, a box the capsule
  around it along its longest side; meshes are not read), for every link but the tool's;
* :func:`box_distance`: signed distance of points to the block, a box standing on the table,
  numerically (numpy) or symbolically (CasADi, for a minimum-distance constraint of the NLP);
* :func:`plan_clearance`: the smallest distance of each link's capsules to the block along a
  plan, by forward kinematics between the stages too, used to refuse a plan before tracking.

Points are sampled along each capsule's segment ``SPACING`` apart; a capsule of radius r is
then inside the union of spheres of radius sqrt(r² + (SPACING/2)²) around the samples, which
is the radius the distances are taken with (conservative).
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin

SPACING = 0.08              # sample points along a capsule's axis [m]
DEFAULT_MARGIN = 0.01       # clearance every other link keeps from the block [m]
CHECK_TOLERANCE = 1e-3      # of the margin, a solved plan may miss (IPOPT's constraint tolerance
                            # and the points between the stages) before it is refused [m]


@dataclass(frozen=True)
class Capsule:
    """Points ``points`` (k × 3, in the frame of ``link``) with radius ``radius`` [m]."""

    link: str
    points: np.ndarray
    radius: float


def _rpy_matrix(rpy) -> np.ndarray:
    return pin.rpy.rpyToMatrix(*rpy)


def _segment(a: np.ndarray, b: np.ndarray, r: float) -> tuple[np.ndarray, float]:
    n = max(1, int(math.ceil(np.linalg.norm(b - a) / SPACING)))
    pts = a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)
    gap = np.linalg.norm(b - a) / n
    return pts, math.hypot(r, gap / 2)


def tool_links(root: ET.Element, tool_frame: str) -> set[str]:
    """The tool: the tool frame's link and, if that is a massless frame on a fixed joint, the
    link it is fixed to (the one that carries the head, as lab.sim.world.prepare_urdf sees it)."""
    out = {tool_frame}
    frame = next((lk for lk in root.findall("link") if lk.get("name") == tool_frame), None)
    for j in root.findall("joint"):
        if (j.find("child").get("link") == tool_frame and j.get("type") == "fixed"
                and frame is not None and frame.find("inertial") is None):
            out.add(j.find("parent").get("link"))
    return out


def unguarded_links(urdf_path, tool_frame: str, capsules: list | None = None) -> list[str]:
    """Links with mass, other than the root and the tool, of which :func:`link_capsules` reads
    no primitive (none declared, or only meshes): the planner cannot keep them clear of the
    object, and a simulator has no shape of them to touch it with.  ``capsules``: that
    function's answer, if the caller has it already."""
    root = ET.parse(urdf_path).getroot()
    children = {j.find("child").get("link") for j in root.findall("joint")}
    if capsules is None:
        capsules = link_capsules(urdf_path, tool_frame)
    guarded = {c.link for c in capsules}
    skip = tool_links(root, tool_frame)
    return [lk.get("name") for lk in root.findall("link")
            if lk.get("name") in children and lk.get("name") not in skip | guarded
            and lk.find("inertial") is not None]


def link_capsules(urdf_path, tool_frame: str) -> list[Capsule]:
    """Capsules from the collision primitives of every link of the URDF but the tool's."""
    root = ET.parse(urdf_path).getroot()
    skip = tool_links(root, tool_frame)
    out = []
    for link in root.findall("link"):
        name = link.get("name")
        if name in skip:
            continue
        for col in link.findall("collision"):
            origin = col.find("origin")
            xyz = np.array([float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None
                                               else "0 0 0").split()])
            R = _rpy_matrix([float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None
                                                else "0 0 0").split()])
            geo = col.find("geometry")
            shape = geo[0] if geo is not None and len(geo) else None
            if shape is None:
                continue
            if shape.tag == "sphere":
                pts, r = xyz[None, :], float(shape.get("radius"))
            elif shape.tag == "cylinder":
                half = R[:, 2] * float(shape.get("length")) / 2
                pts, r = _segment(xyz - half, xyz + half, float(shape.get("radius")))
            elif shape.tag == "box":
                size = np.array([float(v) for v in shape.get("size").split()])
                k = int(np.argmax(size))
                half = R[:, k] * size[k] / 2
                pts, r = _segment(xyz - half, xyz + half,
                                  float(np.linalg.norm(np.delete(size, k)) / 2))
            else:
                continue                       # meshes: not read (give the link primitives)
            out.append(Capsule(name, pts, r))
    return out


def box_distance(p, centre, normal, size):
    """Signed distance of point(s) ``p`` from the block: a box of ``size`` (length along
    ``normal``, width, height) with its footprint centred at ``centre`` (x, y) on the table
    (z = 0), negative inside.  numpy arrays (p: k × 3) or CasADi column vectors (p: 3 × 1)."""
    L, W, H = size
    symbolic = isinstance(p, (ca.SX, ca.MX))
    if symbolic:
        d = p[:2] - centre
        u = ca.fabs(d[0] * normal[0] + d[1] * normal[1]) - L / 2
        w = ca.fabs(-d[0] * normal[1] + d[1] * normal[0]) - W / 2
        h = ca.fabs(p[2] - H / 2) - H / 2
        out = ca.sqrt(ca.fmax(u, 0) ** 2 + ca.fmax(w, 0) ** 2 + ca.fmax(h, 0) ** 2 + 1e-12)
        return out + ca.fmin(ca.fmax(ca.fmax(u, w), h), 0)
    p = np.atleast_2d(p)
    d = p[:, :2] - np.asarray(centre)
    n = np.asarray(normal)[:2]
    e = np.stack([np.abs(d @ n) - L / 2, np.abs(d @ np.array([-n[1], n[0]])) - W / 2,
                  np.abs(p[:, 2] - H / 2) - H / 2], axis=1)
    return np.linalg.norm(np.maximum(e, 0), axis=1) + np.minimum(e.max(axis=1), 0)


def plan_clearance(robot, capsules: list[Capsule], q: np.ndarray, centres: np.ndarray,
                   yaws: np.ndarray, size, between: int = 4) -> dict[str, float]:
    """Smallest distance [m] of each link's capsules to the block along a trajectory: stage
    values q (N × nq), block footprint centres (N × 2) and yaws (N), linearly interpolated
    ``between`` times within each interval."""
    s = np.linspace(0.0, 1.0, between + 1)[:-1]
    Q = np.vstack([q[:-1] + f * np.diff(q, axis=0) for f in s] + [q[-1:]])
    C = np.vstack([centres[:-1] + f * np.diff(centres, axis=0) for f in s] + [centres[-1:]])
    Y = np.concatenate([yaws[:-1] + f * np.diff(yaws) for f in s] + [yaws[-1:]])
    model, data = robot.pin_model, robot.pin_data
    ids = {c.link: model.getFrameId(c.link) for c in capsules}
    best = {c.link: math.inf for c in capsules}
    for qi, ci, yi in zip(Q, C, Y):
        pin.framesForwardKinematics(model, data, qi)
        normal = np.array([math.sin(yi), -math.cos(yi)])
        for c in capsules:
            M = data.oMf[ids[c.link]]
            pts = c.points @ np.asarray(M.rotation).T + np.asarray(M.translation)
            d = float(np.min(box_distance(pts, ci, normal, size))) - c.radius
            best[c.link] = min(best[c.link], d)
    return best


class Clearance:
    """The other links' capsules of a :class:`planners.robot.RobotModel`, kept ``margin`` from
    the block: an NLP constraint per stage, and a check of a solved trajectory."""

    def __init__(self, robot, margin: float | None = None):
        self.robot = robot
        self.margin = float(DEFAULT_MARGIN if margin is None else margin)
        self.capsules = link_capsules(robot.urdf_path, robot.tool_frame)
        self.radii = np.concatenate([np.full(len(c.points), c.radius) for c in self.capsules]
                                    ) if self.capsules else np.zeros(0)
        if self.capsules:
            q = ca.SX.sym("q", robot.nq)
            pts = robot.frame_points(q, [(c.link, p) for c in self.capsules for p in c.points])
            self.points_fn = ca.Function("link_points", [q], [pts], {"cse": True})

    def distances(self, q_r, centre, normal, size):
        """Symbolic distance [m] of each sampled capsule sphere from the block (k × 1)."""
        pts = self.points_fn(q_r)
        return ca.vertcat(*[box_distance(pts[:, i], centre, normal, size) - self.radii[i]
                            for i in range(len(self.radii))])

    def check(self, q, centres, yaws, size) -> dict[str, float]:
        """Links nearer to the block than the margin along a trajectory, with their smallest
        distance [m] (empty: the trajectory is clear)."""
        if not self.capsules:
            return {}
        best = plan_clearance(self.robot, self.capsules, np.asarray(q, float),
                              np.asarray(centres, float), np.asarray(yaws, float), size)
        return {k: v for k, v in best.items() if v < self.margin - CHECK_TOLERANCE}
