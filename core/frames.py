"""Module frames in the neutral pose: how each module is turned relative to the core, and each hinge's axis.

The core frame has +y through slot 1 ("front"), +x through slot 2, +z up. A child's frame is its parent's
frame turned so that +y points out of the parent's slot, then rotated by the child's orientation about that
+y axis, so rotations accumulate along a chain. A hinge's joint axis is its local +x: with accumulated
orientation 0 it is horizontal (pitch: the hinge lifts), at +-90 vertical (yaw: it swings).

Only the tree and the orientations enter, no dimensions: the firmware's fingerprint and the simulator's
geometry read the same rotations.
"""

from __future__ import annotations

import numpy as np

from .body import CORE, Body

SLOT_NORMAL = {0: (0, -1, 0), 1: (0, 1, 0), 2: (1, 0, 0), 3: (-1, 0, 0)}
SLOT_YAW_DEG = {0: 180, 1: 0, 2: -90, 3: 90}  # rotation about z that takes +y to the slot normal


def rot_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def module_rotations(body: Body) -> dict[str, np.ndarray]:
    """Each module's frame in the core frame (neutral pose), by module id."""
    rotations: dict[str, np.ndarray] = {}
    for m in body.modules:  # pre-order: a parent comes before its children
        if m.kind == CORE:
            rotations[m.id] = np.eye(3)
        else:
            assert m.parent is not None and m.slot is not None  # every module but the core has both
            rotations[m.id] = rotations[m.parent] @ rot_z(SLOT_YAW_DEG[m.slot]) @ rot_y(m.orientation)
    return rotations


def joint_axes(body: Body) -> tuple[tuple[int, int, int], ...]:
    """Each hinge's joint axis in the core frame, in hinge order: a unit vector along x, y or z (the
    orientations are multiples of 90 degrees, so it is exact once rounded)."""
    rotations = module_rotations(body)
    axes = []
    for hinge in body.hinges:
        axis = np.rint(rotations[hinge.id][:, 0]).astype(int)
        axes.append((int(axis[0]), int(axis[1]), int(axis[2])))
    return tuple(axes)
