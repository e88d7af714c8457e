"""The hinges of a body in calibration order, each named by its place on the body and by what + does.

The order is the README's hinge order (the CPG's oscillator order, the servo output order, the order
`robotctl inspect` prints), so a person calibrating the robot meets the hinges as every other tool lists them.

A hinge's place: the *limb* it is on - the chain of modules from the nearest branch point (the core, or a
module that carries hinges on two or more of its slots) - its position on that chain (1st, 2nd, ...) and
the side the chain leaves the branch point (front = the core's +y, slot 1; right = +x, slot 2). A hinge
with a branch point beyond it is a *spine* hinge; the others are named hip, knee, ankle by their position
on the limb (rough names, to help a person find the servo; the id is the authority).

What + means comes from the body's geometry in its neutral pose (`sim/geometry.py`): a positive angle turns
the child right-handedly about the hinge axis, so a pitch hinge's + lifts or lowers what hangs from it, and a
yaw hinge's + swings it counter-clockwise (axis up) or clockwise (axis down) seen from above.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.body import BRICK, CORE, HINGE, Body, Module
from ..core.errors import SettingsError
from ..core.geometry import build_geometry
from ..core.modules import load_module_set
from ..core.topology import topology

SIDES = {0: "front", 1: "left", 2: "back", 3: "right"}  # grid headings N, W, S, E in the core frame
ROLES = ("hip", "knee", "ankle")


@dataclass(frozen=True)
class HingePlace:
    id: str
    joint: str  # "yaw" or "pitch"
    role: str  # "spine", "hip", "knee", "ankle" or "joint N"
    ordinal: int  # 1 for the hinge nearest the branch point
    chain: str  # "limb" or "spine"
    base: str  # where the chain starts: "core slot 0 (back)", "slot 2 of brick Body1 (right)"
    positive: str  # what + should do: "lift the limb", "swing the limb clockwise seen from above (toward the left)"

    @property
    def name(self) -> str:
        """E.g. 'Leg00Joint - yaw hinge (hip), 1st on the limb at core slot 0 (back)'."""
        return (
            f"{self.id} - {self.joint} hinge ({self.role}), {_ordinal(self.ordinal)} on the {self.chain} at {self.base}"
        )


def hinge_places(body: Body) -> list[HingePlace]:
    """Every hinge of `body`, in hinge order, with its place and what + does."""
    geometry = build_geometry(body, load_module_set(None))  # the axes' directions do not depend on the module set
    links = {link.name: link for link in geometry.links}
    joints = {j.hinge_id: j for j in geometry.joints}
    carries_hinges = _carries_hinges(body)
    places = []
    for oscillator in topology(body).oscillators:
        hinge = body.module(oscillator.hinge_id)
        path = _path_from_branch(body, hinge, carries_hinges)
        first, base = path[0], body.module(path[0].parent)
        ordinal = sum(m.kind == HINGE for m in path)
        spine = any(_branches(m, carries_hinges) for m in _subtree(body, hinge))
        joint = joints[hinge.id]
        rotation = links[joint.parent].rotation @ joint.rotation  # the hinge frame in the core frame
        chain = "spine" if spine else "limb"
        slot = f"core slot {first.slot}" if base.kind == CORE else f"slot {first.slot} of {base.kind} {base.id}"
        places.append(
            HingePlace(
                id=hinge.id,
                joint=joint.kind,
                role="spine" if spine else (ROLES[ordinal - 1] if ordinal <= len(ROLES) else f"joint {ordinal}"),
                ordinal=ordinal,
                chain=chain,
                base=f"{slot} ({SIDES[first.direction]})",
                positive=_positive(rotation[:, 0], rotation[:, 1], "the body beyond it" if spine else "the limb"),
            )
        )
    return places


def select(places: list[HingePlace], only: str | None) -> list[HingePlace]:
    """The hinges to calibrate: all of them, or the one named `only`."""
    chosen = [p for p in places if only is None or p.id == only]
    if not chosen:
        raise SettingsError(f"{only!r} is not a hinge of this body (hinges: {', '.join(p.id for p in places)})")
    return chosen


def _positive(axis: np.ndarray, outward: np.ndarray, what: str) -> str:
    """What a small positive turn about `axis` does to a part that points `outward` from the hinge."""
    motion = np.cross(axis, outward)  # the velocity of the part's tip under a right-handed turn
    if abs(axis[2]) > 0.5:  # yaw: the axis is vertical
        sense = "counter-clockwise" if axis[2] > 0 else "clockwise"
        return f"swing {what} {sense} seen from above (toward the {_side(motion)})"
    return f"{'lift' if motion[2] > 0 else 'lower'} {what}"


def _side(vector: np.ndarray) -> str:
    x, y = vector[0], vector[1]
    if abs(y) >= abs(x):
        return "front" if y > 0 else "back"
    return "right" if x > 0 else "left"


def _carries_hinges(body: Body) -> dict[str, bool]:
    """Per module: whether its subtree (itself included) holds a hinge."""
    out: dict[str, bool] = {}
    for m in reversed(body.modules):  # pre-order reversed: children before parents
        out[m.id] = m.kind == HINGE or any(out[child] for _, child in m.children)
    return out


def _branches(module: Module, carries_hinges: dict[str, bool]) -> bool:
    return module.kind in (CORE, BRICK) and sum(carries_hinges[child] for _, child in module.children) >= 2


def _path_from_branch(body: Body, module: Module, carries_hinges: dict[str, bool]) -> list[Module]:
    """The modules from just after the nearest branch point (or the core) above `module` down to it."""
    path = [module]
    while True:
        parent = body.module(path[0].parent)
        if parent.kind == CORE or _branches(parent, carries_hinges):
            return path
        path.insert(0, parent)


def _subtree(body: Body, module: Module) -> list[Module]:
    out, stack = [], [module]
    while stack:
        m = stack.pop()
        out.append(m)
        stack.extend(body.module(child) for _, child in m.children)
    return out


def _ordinal(n: int) -> str:
    suffix = "th" if 10 <= n % 100 <= 20 else {1: "st", 2: "nd", 3: "rd"}.get(n % 10, "th")
    return f"{n}{suffix}"
