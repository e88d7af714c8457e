"""A body's 3-D shape in the neutral pose: module poses, rigid links, joints, masses and inertias.

Frames and joint axes are `core.frames`' (the firmware's fingerprint reads the same rotations). Positive
joint angles turn the child right-handedly about the axis.

Rigid links: the core and every brick or hinge frame reachable from it without crossing a joint form the
base link; each hinge starts a new link (its servo side and everything rigidly behind it). The simulator
and the URDF export both build from these links.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .body import BRICK, CORE, HINGE, Body
from .errors import BodyError
from .frames import SLOT_NORMAL, module_rotations
from .modules import ModuleSet

# Boxes of modules not attached to each other may interpenetrate this much (m): the paper-era bricks overlap
# each neighbour by 1.5 mm per face by design (0.041 m boxes 0.038 m apart), so two diagonal neighbours 3 mm.
OVERLAP_TOLERANCE = 3.5e-3


@dataclass
class Box:
    module_id: str
    size: np.ndarray  # extents along the box's own axes
    rotation: np.ndarray  # box axes in the frame it is expressed in
    position: np.ndarray
    mass: float

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        half = np.abs(self.rotation) @ (self.size / 2)
        return self.position - half, self.position + half


@dataclass
class Link:
    name: str
    hinge_id: str | None  # None for the base link
    rotation: np.ndarray  # link frame in the core frame (neutral pose)
    position: np.ndarray
    boxes: list[Box] = field(default_factory=list)  # in the link frame

    @property
    def mass(self) -> float:
        return sum(b.mass for b in self.boxes)

    def com(self) -> np.ndarray:
        return np.asarray(
            sum(b.mass * b.position for b in self.boxes) / self.mass, dtype=float
        )  # summed in order, as ever

    def inertia(self) -> np.ndarray:
        """Inertia tensor about the link's centre of mass, in the link frame (solid boxes)."""
        com = self.com()
        total = np.zeros((3, 3))
        for b in self.boxes:
            a, c, d = b.size
            local = b.mass / 12.0 * np.diag([c * c + d * d, a * a + d * d, a * a + c * c])
            r = b.position - com
            total += b.rotation @ local @ b.rotation.T + b.mass * (r @ r * np.eye(3) - np.outer(r, r))
        return total


@dataclass
class Joint:
    hinge_id: str
    parent: str  # link names
    child: str
    rotation: np.ndarray  # joint frame relative to the parent link frame; the axis is the joint frame's +x
    position: np.ndarray
    kind: str  # "yaw" or "pitch"
    lower: float
    upper: float
    torque: float
    speed: float


@dataclass
class Geometry:
    body: Body
    modules: ModuleSet
    links: list[Link]
    joints: list[Joint]  # in hinge order
    boxes: list[Box]  # every box in the core frame, neutral pose

    @property
    def mass(self) -> float:
        return sum(link.mass for link in self.links)

    @property
    def lowest_point(self) -> float:
        return float(min(b.aabb()[0][2] for b in self.boxes))

    def joint_kinds(self) -> dict[str, str]:
        return {j.hinge_id: j.kind for j in self.joints}


def build_geometry(body: Body, modules: ModuleSet) -> Geometry:
    """Place every module, group them into links and check that no two modules' boxes overlap."""
    placed = _Placement(modules)
    rotations = module_rotations(body)
    for m in body.modules:
        rotation = rotations[m.id]
        if m.kind == CORE:
            placed.core(m.id, rotation)
            continue
        assert m.parent is not None and m.slot is not None  # every module but the core has both
        p_rot, p_centre, distance = placed.slots[m.parent]
        parent = body.module(m.parent)
        origin = p_centre + p_rot @ (np.array(SLOT_NORMAL[m.slot], dtype=np.float64) * distance)
        placed.link_of[m.id] = placed.link_of[m.parent] if parent.kind != HINGE else _hinge_link_name(parent.id)
        if m.kind == BRICK:
            placed.brick(m.id, rotation, origin)
        else:
            placed.hinge(m.id, rotation, origin)
    geometry = Geometry(body, modules, list(placed.links.values()), placed.joints, placed.boxes)
    _check_overlaps(geometry)
    return geometry


@dataclass
class _Placement:
    """The modules placed so far, in pre-order: each module's rotation, the point its child slots are measured
    from and their distance from it (`slots`), the link that carries it (`link_of`; a hinge: its frame side),
    the links, the joints and every box in the core frame."""

    spec: ModuleSet
    slots: dict[str, tuple[np.ndarray, np.ndarray, float]] = field(default_factory=dict)
    link_of: dict[str, str] = field(default_factory=dict)
    links: dict[str, Link] = field(default_factory=dict)
    joints: list[Joint] = field(default_factory=list)
    boxes: list[Box] = field(default_factory=list)

    def core(self, module_id: str, rotation: np.ndarray) -> None:
        """The core, at the origin: the base link's frame."""
        origin = np.zeros(3)
        link = Link(module_id, None, rotation, origin)
        self.links[link.name] = link
        self.link_of[module_id] = link.name
        self.slots[module_id] = (rotation, origin, self.spec.core.slot_distance)
        self.add_box(link, module_id, self.spec.core.size, rotation, origin, self.spec.core.mass)

    def brick(self, module_id: str, rotation: np.ndarray, origin: np.ndarray) -> None:
        """A brick, on its parent's link: its child slots are measured from its centre."""
        brick = self.spec.brick
        centre = origin + rotation @ np.array([0.0, brick.slot_distance, 0.0])
        self.slots[module_id] = (rotation, centre, brick.slot_distance)
        self.add_box(self.links[self.link_of[module_id]], module_id, brick.size, rotation, centre, brick.mass)

    def hinge(self, module_id: str, rotation: np.ndarray, origin: np.ndarray) -> None:
        """A hinge: its frame side's boxes on its parent's link, its servo side's on a new link, joined by a joint
        about its axis."""
        hinge = self.spec.hinge
        self.slots[module_id] = (rotation, origin, hinge.child_offset)
        axis_point = origin + rotation @ np.array([0.0, hinge.axis_offset, 0.0])
        child_link = Link(_hinge_link_name(module_id), module_id, rotation, axis_point)
        self.links[child_link.name] = child_link
        parent_link = self.links[self.link_of[module_id]]
        for hb in hinge.boxes:
            length, width, height = hb.size
            centre = origin + rotation @ np.array([0.0, hb.center, 0.0])
            target = parent_link if hb.side == "frame" else child_link
            self.add_box(target, module_id, (width, length, height), rotation, centre, hb.mass)
        axis = rotation @ np.array([1.0, 0.0, 0.0])
        self.joints.append(
            Joint(
                hinge_id=module_id,
                parent=parent_link.name,
                child=child_link.name,
                rotation=parent_link.rotation.T @ rotation,
                position=parent_link.rotation.T @ (axis_point - parent_link.position),
                kind="yaw" if abs(axis[2]) > 0.5 else "pitch",
                lower=-hinge.range_rad,
                upper=hinge.range_rad,
                torque=hinge.torque,
                speed=hinge.speed,
            )
        )

    def add_box(
        self,
        link: Link,
        module_id: str,
        size: Sequence[float] | np.ndarray,
        rotation: np.ndarray,
        position: np.ndarray,
        mass: float,
    ) -> None:
        """Add a box given in the core frame to a link (stored in the link frame)."""
        size = np.asarray(size, dtype=float)
        self.boxes.append(Box(module_id, size, rotation, position, mass))
        local_r = link.rotation.T @ rotation
        local_p = link.rotation.T @ (position - link.position)
        link.boxes.append(Box(module_id, size, local_r, local_p, mass))


def _hinge_link_name(hinge_id: str) -> str:
    return f"{hinge_id}_link"


def _check_overlaps(geometry: Geometry) -> None:
    body = geometry.body
    adjacent = {frozenset((m.id, m.parent)) for m in body.modules if m.parent}
    boxes = geometry.boxes
    bounds = [b.aabb() for b in boxes]
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            a, b = boxes[i].module_id, boxes[j].module_id
            if a == b or frozenset((a, b)) in adjacent:
                continue
            depth = np.minimum(bounds[i][1], bounds[j][1]) - np.maximum(bounds[i][0], bounds[j][0])
            if np.all(depth > OVERLAP_TOLERANCE):
                raise BodyError(
                    f"{body.source}: module {b!r} overlaps module {a!r} "
                    f"(by {1000 * depth.min():.1f} mm with the {geometry.modules.name} module set)"
                )
