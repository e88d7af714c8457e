"""Module specifications (dimensions, masses, joint range, servo limits) from `data/modules.toml`.

One data file feeds the simulator (geometry, masses, servo model) and the firmware (joint range), so the
two cannot disagree about the robot they drive.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from importlib import resources
from typing import Any

from .errors import ModuleSpecError


@dataclass(frozen=True)
class BlockSpec:
    """A core or brick: a box with four side slots."""

    size: tuple[float, float, float]
    mass: float
    slot_distance: float


@dataclass(frozen=True)
class HingeBox:
    """One box of a hinge, in the hinge frame (chain length, axis width, height)."""

    side: str  # "frame" moves with the parent, "servo" with the child
    size: tuple[float, float, float]
    center: float
    mass: float


@dataclass(frozen=True)
class HingeSpec:
    axis_offset: float
    child_offset: float
    range_rad: float
    torque: float
    speed: float
    boxes: tuple[HingeBox, ...]

    @property
    def mass(self) -> float:
        return sum(box.mass for box in self.boxes)


@dataclass(frozen=True)
class ModuleSet:
    name: str
    description: str
    friction: float
    core: BlockSpec
    brick: BlockSpec
    hinge: HingeSpec


def _block(table: dict[str, Any]) -> BlockSpec:
    return BlockSpec(tuple(table["size"]), float(table["mass"]), float(table["slot_distance"]))


def _hinge(table: dict[str, Any]) -> HingeSpec:
    boxes = tuple(HingeBox(b["side"], tuple(b["size"]), float(b["center"]), float(b["mass"])) for b in table["boxes"])
    return HingeSpec(
        axis_offset=float(table["axis_offset"]),
        child_offset=float(table["child_offset"]),
        range_rad=math.radians(float(table["range_deg"])),
        torque=float(table["torque"]),
        speed=float(table["speed"]),
        boxes=boxes,
    )


def _load_table() -> dict[str, Any]:
    return tomllib.loads(resources.files(__package__).joinpath("data/modules.toml").read_text())


def module_set_names() -> list[str]:
    return sorted(_load_table()["sets"])


def load_module_set(name: str | None = None) -> ModuleSet:
    """The named module set; `None` gives the default (the physical V1 modules)."""
    table = _load_table()
    name = name or table["default"]
    if name not in table["sets"]:
        raise ModuleSpecError(f"unknown module set {name!r} (expected one of: {', '.join(sorted(table['sets']))})")
    s = table["sets"][name]
    return ModuleSet(
        name, s["description"], float(s["friction"]), _block(s["core"]), _block(s["brick"]), _hinge(s["hinge"])
    )
