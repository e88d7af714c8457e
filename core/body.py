"""Robot bodies in the Revolve YAML format: loading, validation and grid cells.

A body is a tree of modules hanging from the core. Each module hangs from a slot of its parent by its own
slot 0. Core and brick have slots 0-3 (0 = -y "back", 1 = +y "front", 2 = +x, 3 = -x); a brick's slot 0 is
its attachment, so children go on 1 (straight on), 2 and 3 (sideways); a hinge has one child slot, 1.

Module order is the tree's depth-first pre-order with children visited by ascending slot number. The hinge
order - the CPG's oscillator order, the servo output order and the weight layout - is this order restricted
to hinges. It depends only on the tree, never on the order of keys in the file.

Grid cells follow the paper's CPG layout: the core sits at (0, 0) facing north; a child is one cell from its
parent in direction (parent direction + slot turn) mod 4, with turns N=0, W=1, S=2, E=3, slot turns
0->S, 1->N, 2->E, 3->W and steps N=(+1,0), W=(0,-1), S=(-1,0), E=(0,+1). Orientation does not enter.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from .errors import BodyError
from .files import refuse_unknown_keys

CORE, BRICK, HINGE = "core", "brick", "hinge"
MODULE_TYPES = {
    "Core": CORE,
    "CoreComponent": CORE,
    "FixedBrick": BRICK,
    "FixedBrickSensor": BRICK,
    "ActiveHinge": HINGE,
}
CHILD_SLOTS = {CORE: (0, 1, 2, 3), BRICK: (1, 2, 3), HINGE: (1,)}
SLOT_TURN = {0: 2, 1: 0, 2: 3, 3: 1}
STEP = {0: (1, 0), 1: (0, -1), 2: (-1, 0), 3: (0, 1)}
DOCUMENT_KEYS = ("id", "body", "brain")  # `brain`: the authors' learner settings, informative only
MODULE_KEYS = ("id", "type", "params", "orientation", "children", "slot")  # `slot`: ignored, as by the original parser
SUITE = ("spider9", "spider13", "spider17", "gecko7", "gecko12", "gecko17", "babyA", "babyB", "babyC")


@dataclass(frozen=True)
class Module:
    id: str
    kind: str  # CORE, BRICK or HINGE
    type_name: str  # as written in the file
    parent: str | None
    slot: int | None  # the parent's slot this module hangs from
    orientation: int  # degrees about the slot normal, as written
    cell: tuple[int, int]
    direction: int  # grid heading: N=0, W=1, S=2, E=3
    children: tuple[tuple[int, str], ...]  # (slot, child id), ascending slot


@dataclass(frozen=True)
class Body:
    name: str
    source: str
    modules: tuple[Module, ...]  # depth-first pre-order, core first

    @property
    def core(self) -> Module:
        return self.modules[0]

    @property
    def hinges(self) -> tuple[Module, ...]:
        return tuple(m for m in self.modules if m.kind == HINGE)

    @property
    def bricks(self) -> tuple[Module, ...]:
        return tuple(m for m in self.modules if m.kind == BRICK)

    def module(self, module_id: str) -> Module:
        return next(m for m in self.modules if m.id == module_id)


def suite_path(name: str) -> Path:
    return Path(str(resources.files(__package__).joinpath(f"data/robots/{name}.yaml")))


def load_body(spec: str | Path) -> Body:
    """A suite robot by name (`spider9`) or a Revolve YAML file by path."""
    if isinstance(spec, str) and spec in SUITE:
        return parse_body(suite_path(spec).read_text(), source=f"{spec} (built-in)", name=spec)
    path = Path(spec)
    if not path.is_file():
        raise BodyError(f"{spec}: no such body file, and not a suite robot (expected one of: {', '.join(SUITE)})")
    return parse_body(path.read_text(), source=str(path), name=path.stem)


def parse_body(text: str, source: str = "<string>", name: str = "body") -> Body:
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise BodyError(f"{source}: malformed YAML{where}: {problem}") from None
    return body_from_document(document, source, name)


def body_from_document(document: object, source: str = "<string>", name: str = "body") -> Body:
    """A body from a loaded YAML document (`parse_body`), or from one built in memory (`body_generator`)."""
    if not isinstance(document, dict) or not isinstance(document.get("body"), dict):
        raise BodyError(f"{source}: field 'body': expected a module tree under a top-level 'body' key")
    refuse_unknown_keys(document, DOCUMENT_KEYS, f"{source}: top level", BodyError)
    walk = _Walk(source)
    _walk(document["body"], None, None, 0, (0, 0), walk)
    modules = [m for m in walk.modules if m is not None]  # every placeholder was filled
    if modules[0].kind != CORE:
        raise BodyError(
            f"{source}: module {modules[0].id!r}: field 'type': the root must be a Core, not {modules[0].type_name!r}"
        )
    if not any(m.kind == HINGE for m in modules):
        raise BodyError(f"{source}: the body has no ActiveHinge modules, so there is nothing to control")
    return Body(name=name, source=source, modules=tuple(modules))


@dataclass
class _Walk:
    """What walking a body's tree gathers: its modules in pre-order (a placeholder, None, while a module's children
    are walked), and the ids and grid cells taken so far, by whom."""

    source: str
    modules: list[Module | None] = field(default_factory=list)
    ids: dict[str, str | None] = field(default_factory=dict)  # module id -> its parent's
    cells: dict[tuple[int, int], str] = field(default_factory=dict)  # grid cell -> module id


def _walk(
    node: object, parent: str | None, slot: int | None, direction: int, cell: tuple[int, int], walk: _Walk
) -> None:
    """The module `node` and, by ascending slot, its children, each checked before its children are walked."""
    where = f"{walk.source}: module under {parent!r} slot {slot}" if parent else f"{walk.source}: root module"
    if not isinstance(node, dict):
        raise BodyError(f"{where}: expected a mapping with 'id' and 'type', got {node!r}")
    module_id = node.get("id")
    if not isinstance(module_id, (str, int)) or module_id == "":
        raise BodyError(f"{where}: field 'id': missing or empty")
    module_id = str(module_id)
    where = f"{walk.source}: module {module_id!r}"
    refuse_unknown_keys(node, MODULE_KEYS, where, BodyError)
    if module_id in walk.ids:
        raise BodyError(f"{where}: field 'id': duplicate id (also used under {walk.ids[module_id]!r})")
    walk.ids[module_id] = parent
    type_name, kind = _module_type(node, parent, where)
    orientation = node.get("orientation", 0)
    if isinstance(orientation, bool) or not isinstance(orientation, (int, float)) or orientation % 90 != 0:
        raise BodyError(f"{where}: field 'orientation': {orientation!r} is not a multiple of 90 degrees")
    if cell in walk.cells:
        raise BodyError(
            f"{where}: field 'children' of {parent!r}, slot {slot}: grid cell {cell} is already taken by module "
            f"{walk.cells[cell]!r}"
        )
    walk.cells[cell] = module_id
    children = node.get("children") or {}
    slots = _child_slots(children, kind, type_name, where)
    index = len(walk.modules)
    walk.modules.append(None)  # placeholder keeps pre-order while children are walked
    child_ids = []
    for child_slot, key in slots:
        child_dir = (direction + SLOT_TURN[child_slot]) % 4
        step = STEP[child_dir]
        child_cell = (cell[0] + step[0], cell[1] + step[1])
        _walk(children[key], module_id, child_slot, child_dir, child_cell, walk)
        child_ids.append((child_slot, str(children[key]["id"])))
    walk.modules[index] = Module(
        module_id, kind, type_name, parent, slot, int(orientation), cell, direction, tuple(child_ids)
    )


def _module_type(node: dict[Any, Any], parent: str | None, where: str) -> tuple[str, str]:
    """The module's type as written and its kind: a known type, and a core only at the root."""
    type_name = node.get("type")
    if type_name not in MODULE_TYPES:
        raise BodyError(
            f"{where}: field 'type': unknown module type {type_name!r} (expected one of: {', '.join(MODULE_TYPES)})"
        )
    kind = MODULE_TYPES[type_name]
    if parent is not None and kind == CORE:
        raise BodyError(f"{where}: field 'type': a {type_name} can only be the root")
    return type_name, kind


def _child_slots(children: object, kind: str, type_name: str, where: str) -> list[tuple[int, object]]:
    """The children's slots, each with its key in the file, in ascending order: slots the module has, none twice."""
    if not isinstance(children, dict):
        raise BodyError(
            f"{where}: field 'children': expected a map from slot number to module, got {type(children).__name__}"
        )
    slots: list[tuple[int, object]] = []
    for key in children:
        child_slot = _slot_number(key)
        if child_slot not in CHILD_SLOTS[kind]:
            raise BodyError(
                f"{where}: field 'children': slot {key!r} does not exist on a {type_name} "
                f"(child slots: {', '.join(map(str, CHILD_SLOTS[kind]))})"
            )
        if any(child_slot == taken for taken, _ in slots):
            raise BodyError(f"{where}: field 'children': slot {child_slot} is given twice")
        slots.append((child_slot, key))
    slots.sort(key=lambda pair: pair[0])
    return slots


def _slot_number(key: object) -> int | None:
    if isinstance(key, bool):
        return None
    if isinstance(key, int):
        return key
    if isinstance(key, str) and key.strip().lstrip("-").isdigit():
        return int(key)
    return None
