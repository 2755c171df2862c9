"""Write data/robots/ur5_push.urdf: the UR5 of example-robot-data with a push rod.

    python data/robots/make_ur5_push.py        # needs example-robot-data (a test dependency)

From the installed ``ur_description/urdf/ur5_robot.urdf`` it keeps the six revolute joints
(origins, axes, position / velocity / effort limits) and the seven links' inertials as they are,
and changes only what this project cannot use or needs in addition:

* each link's collision mesh becomes the cylinder that bounds the mesh's vertices, along the
  axis of the mesh's longest extent (pybullet and the planner's clearance check then see the
  same primitive; the mesh files stay in the package).  Visuals are that cylinder too;
* ROS-only parts (gazebo, transmissions, the ``world``/``base``/``ee_link``/``tool0`` frames)
  are dropped;
* a push rod is mounted on the flange (at ``tool0``, along its z axis): an aluminium rod
  Ø20 mm, ``ROD_LENGTH`` long, with a spherical head; the link ``tool_frame`` is the head's
  centre.  The head has no collision shape on purpose: the protocol's ``robot.tool_radius``
  declares it (lab.world.prepare_urdf puts the sphere at the tool frame).
"""
from __future__ import annotations

import importlib.metadata
import math
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "ur5_push.urdf"
ROD_LENGTH = 0.20          # flange to the head's centre [m]
ROD_RADIUS = 0.01          # [m]
HEAD_RADIUS = 0.025        # [m], as the protocol's tool_radius
ALUMINIUM = 2700.0         # [kg/m³]
KEEP_LINKS = ("base_link", "shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link",
              "wrist_2_link", "wrist_3_link")


def ur5_source() -> Path:
    dist = importlib.metadata.distribution("example-robot-data")
    hits = [f for f in dist.files or () if str(f).endswith("ur_description/urdf/ur5_robot.urdf")]
    if not hits:
        raise SystemExit("example-robot-data ships no ur5_robot.urdf")
    return Path(dist.locate_file(hits[0]))


def stl_vertices(path: Path) -> np.ndarray:
    """Vertices of a binary STL file (n × 3)."""
    data = path.read_bytes()
    n = struct.unpack("<I", data[80:84])[0]
    rec = np.dtype([("normal", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    return np.frombuffer(data[84:84 + rec.itemsize * n], dtype=rec)["v"].reshape(-1, 3)


def bounding_cylinder(v: np.ndarray) -> tuple[np.ndarray, str, float, float]:
    """(centre, rpy, radius, length) of the cylinder along the longest bounding-box axis of the
    vertices that contains them all."""
    lo, hi = v.min(axis=0), v.max(axis=0)
    axis = int(np.argmax(hi - lo))
    others = [i for i in range(3) if i != axis]
    centre = (lo + hi) / 2
    radius = float(np.max(np.linalg.norm(v[:, others] - centre[others], axis=1)))
    rpy = {0: "0 1.5707963267949 0", 1: "1.5707963267949 0 0", 2: "0 0 0"}[axis]
    return centre, rpy, radius, float(hi[axis] - lo[axis])


def _cylinder(parent: ET.Element, tag: str, centre, rpy: str, radius: float, length: float):
    el = ET.SubElement(parent, tag)
    ET.SubElement(el, "origin", xyz=" ".join(f"{c:.5f}" for c in centre), rpy=rpy)
    ET.SubElement(ET.SubElement(el, "geometry"), "cylinder", radius=f"{radius:.5f}",
                  length=f"{length:.5f}")


def push_rod() -> tuple[ET.Element, ET.Element, ET.Element, ET.Element]:
    """The rod link, its joint on the flange, the tool_frame link and its joint."""
    m_rod = ALUMINIUM * math.pi * ROD_RADIUS ** 2 * ROD_LENGTH
    m_head = ALUMINIUM * 4 / 3 * math.pi * HEAD_RADIUS ** 3
    m = m_rod + m_head
    z_rod, z_head = ROD_LENGTH / 2, ROD_LENGTH
    z_com = (m_rod * z_rod + m_head * z_head) / m
    # about the COM: rod (solid cylinder along z) and head (solid sphere), parallel axes
    i_xx = (m_rod * (3 * ROD_RADIUS ** 2 + ROD_LENGTH ** 2) / 12 + m_rod * (z_rod - z_com) ** 2
            + 0.4 * m_head * HEAD_RADIUS ** 2 + m_head * (z_head - z_com) ** 2)
    i_zz = m_rod * ROD_RADIUS ** 2 / 2 + 0.4 * m_head * HEAD_RADIUS ** 2
    rod = ET.Element("link", name="push_rod")
    inertial = ET.SubElement(rod, "inertial")
    ET.SubElement(inertial, "origin", xyz=f"0 0 {z_com:.5f}")
    ET.SubElement(inertial, "mass", value=f"{m:.5f}")
    ET.SubElement(inertial, "inertia", ixx=f"{i_xx:.4e}", iyy=f"{i_xx:.4e}", izz=f"{i_zz:.4e}",
                  ixy="0", ixz="0", iyz="0")
    _cylinder(rod, "visual", (0, 0, z_rod), "0 0 0", ROD_RADIUS, ROD_LENGTH)
    head = ET.SubElement(rod, "visual")
    ET.SubElement(head, "origin", xyz=f"0 0 {z_head:.5f}")
    ET.SubElement(ET.SubElement(head, "geometry"), "sphere", radius=f"{HEAD_RADIUS}")
    mount = ET.Element("joint", name="push_rod_mount", type="fixed")
    ET.SubElement(mount, "parent", link="wrist_3_link")
    ET.SubElement(mount, "child", link="push_rod")
    ET.SubElement(mount, "origin", xyz="0 0.0823 0", rpy="-1.5707963267949 0 0")  # = tool0
    frame = ET.Element("link", name="tool_frame")
    tip = ET.Element("joint", name="tool_frame_joint", type="fixed")
    ET.SubElement(tip, "parent", link="push_rod")
    ET.SubElement(tip, "child", link="tool_frame")
    ET.SubElement(tip, "origin", xyz=f"0 0 {z_head:.5f}")
    return rod, mount, frame, tip


def build(source: Path) -> ET.Element:
    src = ET.parse(source).getroot()
    meshes = source.parent.parent / "meshes" / "ur5" / "collision"
    out = ET.Element("robot", name="ur5_push")
    for link in src.findall("link"):
        name = link.get("name")
        if name not in KEEP_LINKS:
            continue
        new = ET.SubElement(out, "link", name=name)
        new.append(link.find("inertial"))
        mesh = link.find("collision/geometry/mesh").get("filename").rsplit("/", 1)[-1]
        fit = bounding_cylinder(stl_vertices(meshes / mesh))
        _cylinder(new, "visual", *fit)
        _cylinder(new, "collision", *fit)
    for joint in src.findall("joint"):
        if joint.get("type") == "revolute":
            for dyn in joint.findall("dynamics"):
                joint.remove(dyn)
            out.append(joint)
    for el in push_rod():
        out.append(el)
    return out


def text() -> str:
    """The URDF file's contents, from the installed example-robot-data."""
    source = ur5_source()
    root = build(source)
    ET.indent(root)
    head = (f"\n  Generated by data/robots/make_ur5_push.py from example-robot-data "
            f"{importlib.metadata.version('example-robot-data')}\n  ({source.name}: joints, "
            f"limits and inertials unchanged; collision meshes replaced by their bounding\n"
            f"  cylinders; a {ROD_LENGTH:.2f} m push rod with a r = {HEAD_RADIUS} m head on the "
            f"flange, tool_frame at the head's\n  centre, the head's collision sphere left to the "
            f"protocol's tool_radius).  Do not edit: re-run the script.\n")
    return f'<?xml version="1.0"?>\n<!--{head}-->\n{ET.tostring(root, encoding="unicode")}\n'


def main() -> None:
    OUT.write_text(text())
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
