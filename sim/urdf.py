"""URDF export of a body's geometry: what the simulator loads, and what other tools can view."""

from __future__ import annotations

import warnings
from xml.etree import ElementTree as ET

import numpy as np
from scipy.spatial.transform import Rotation

from ..core.geometry import Geometry

COLOURS = {"core": "0.85 0.2 0.2 1", "brick": "0.2 0.3 0.85 1", "hinge": "0.9 0.9 0.9 1"}


def _numbers(values) -> str:
    return " ".join(f"{0.0 if abs(v) < 1e-12 else v:.9g}" for v in values)


def _origin(parent: ET.Element, rotation: np.ndarray, position: np.ndarray) -> None:
    with warnings.catch_warnings():  # right-angle rotations hit gimbal lock; any valid rpy will do
        warnings.simplefilter("ignore", UserWarning)
        rpy = Rotation.from_matrix(rotation).as_euler("xyz")  # URDF: fixed-axis roll, pitch, yaw
    ET.SubElement(parent, "origin", xyz=_numbers(position), rpy=_numbers(rpy))


def to_urdf(geometry: Geometry) -> str:
    body = geometry.body
    kind = {m.id: m.kind for m in body.modules}
    robot = ET.Element("robot", name=body.name)
    for colour_name, rgba in COLOURS.items():
        ET.SubElement(ET.SubElement(robot, "material", name=colour_name), "color", rgba=rgba)
    for link in geometry.links:
        element = ET.SubElement(robot, "link", name=link.name)
        inertial = ET.SubElement(element, "inertial")
        _origin(inertial, np.eye(3), link.com())
        ET.SubElement(inertial, "mass", value=f"{link.mass:.9g}")
        i = link.inertia()
        ET.SubElement(
            inertial,
            "inertia",
            **{
                f"i{a}{b}": _numbers([i["xyz".index(a), "xyz".index(b)]])
                for a, b in ("xx", "xy", "xz", "yy", "yz", "zz")
            },
        )
        for box in link.boxes:
            for tag in ("visual", "collision"):
                shape = ET.SubElement(element, tag, name=box.module_id)
                _origin(shape, box.rotation, box.position)
                ET.SubElement(ET.SubElement(shape, "geometry"), "box", size=_numbers(box.size))
                if tag == "visual":
                    ET.SubElement(shape, "material", name=kind[box.module_id])
    for joint in geometry.joints:
        element = ET.SubElement(robot, "joint", name=joint.hinge_id, type="revolute")
        _origin(element, joint.rotation, joint.position)
        ET.SubElement(element, "parent", link=joint.parent)
        ET.SubElement(element, "child", link=joint.child)
        ET.SubElement(element, "axis", xyz="1 0 0")
        ET.SubElement(
            element,
            "limit",
            lower=f"{joint.lower:.9g}",
            upper=f"{joint.upper:.9g}",
            effort=f"{joint.torque:.9g}",
            velocity=f"{joint.speed:.9g}",
        )
    ET.indent(robot)
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"
