"""Newborn bodies: random ones, and children of two parents, as the paper's robots are made (Lan et al.: a body
is a random combination of its parents'), written as body YAML (`core.body`).

Valid by construction: a body grows one module at a time from its core, each added only if the body with it
still loads (`parse_body`: a free grid cell) and builds (`build_geometry`: no two modules' boxes overlap in the
module set's dimensions), and never past MAX_HINGES hinges (the core's one PCA9685 has 16 channels). Every brick
lies flat and a hinge's axis is vertical or horizontal: a module's roll about its chain (its orientation plus its
parent's roll) is 0 for a brick, 0 or 90 for a hinge, as in the suite (a brick after a hinge at 90 has -90), so no
slot points into the floor. A child is parent A with one of its subtrees (a module and what hangs from it)
replaced by a subtree of parent B, hung from the same slot, its first module's orientation set so that the part
keeps its rolls; B's part keeps its module ids, suffixed where A already uses one. Both draw everything from one
seeded generator: a seed gives the same body.

Hand-written: the grow-and-check loop and the subtree exchange are the field's own operators (Revolve's
morphology mutation and crossover), on this project's body tree; no library has them for this format.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import yaml

from .body import BRICK, CHILD_SLOTS, CORE, HINGE, MODULE_TYPES, Body, body_from_document
from .errors import BodyError
from .geometry import build_geometry
from .modules import load_module_set

MAX_HINGES = 16  # one PCA9685: a channel per hinge
MODULES = (6, 30)  # a random body's size, drawn uniformly (the core included): the suite's spans 13-33
HINGE_SHARE = 0.55  # of the modules added, about this share are hinges (the suite: 0.47-0.52 of its non-core)
TRIES = 50  # a child's subtree exchanges tried before the two parents are said to have no valid child
Tree = dict[str, Any]  # a module as the YAML file has it: id, type, orientation, children {slot: module}
TYPE = {kind: name for name, kind in reversed(MODULE_TYPES.items())}  # kind -> the type name written


def random_body(seed: int, name: str | None = None, modules: str | None = None) -> Body:
    """A body of MODULES[0]..MODULES[1] modules (at least one hinge), grown at random from a core."""
    rng = np.random.default_rng(seed)
    checker = _Checker(modules)
    size = int(rng.integers(MODULES[0], MODULES[1] + 1))
    root: Tree = {"id": "Core", "type": TYPE[CORE], "children": {}}
    free = [(root, slot, 0) for slot in CHILD_SLOTS[CORE]]  # (module, its free slot, its roll)
    count, hinges = 1, 0
    while count < size and free:
        parent, slot, parent_roll = free.pop(int(rng.integers(len(free))))
        kind = HINGE if hinges == 0 or (hinges < MAX_HINGES and rng.random() < HINGE_SHARE) else BRICK
        roll = int(rng.choice((0, 90))) if kind == HINGE else 0  # the joint's axis vertical or horizontal
        node: Tree = {"id": f"{kind}{count}", "type": TYPE[kind], "orientation": roll - parent_roll, "children": {}}
        parent["children"][slot] = node
        if not checker.valid(root):
            del parent["children"][slot]  # that slot's cell is taken or its boxes would overlap: closed
            continue
        count, hinges = count + 1, hinges + (kind == HINGE)
        free += [(node, s, roll) for s in CHILD_SLOTS[kind]]
    return _body(root, name or f"random{seed}")


def cross(a: Body, b: Body, seed: int, name: str | None = None, modules: str | None = None) -> Body:
    """A child of `a` and `b`: `a` with one of its subtrees replaced by one of `b`'s (see the module's docstring)."""
    rng = np.random.default_rng(seed)
    checker = _Checker(modules)
    tree_a, tree_b = tree_of(a), tree_of(b)
    slots_a, hung_b, rolls_b = len(_hung(tree_a)), _hung(tree_b), _rolls(tree_b)
    for _ in range(TRIES):
        child = copy.deepcopy(tree_a)
        parent, slot, _ = _hung(child)[int(rng.integers(slots_a))]
        b_parent, _, b_part = hung_b[int(rng.integers(len(hung_b)))]
        part = copy.deepcopy(b_part)
        part["orientation"] += rolls_b[b_parent["id"]] - _rolls(child)[parent["id"]]  # the part's rolls kept
        parent["children"][slot] = part
        _rename(part, {m["id"] for m in _modules(child) if not _within(m, part)})  # the rest of the body
        if _hinges(child) and checker.valid(child):
            return _body(child, name or f"{a.name}x{b.name}")
    raise BodyError(
        f"{a.name} x {b.name}: no valid child in {TRIES} exchanges of their subtrees (each overlapped, took a "
        f"taken cell, had more than {MAX_HINGES} hinges or none); try another seed"
    )


def tree_of(body: Body) -> Tree:
    """The body's module tree as its YAML file holds it."""

    def node(module_id: str) -> Tree:
        m = body.module(module_id)
        out: Tree = {"id": m.id, "type": m.type_name} | ({} if m.kind == CORE else {"orientation": m.orientation})
        return out | {"children": {s: node(c) for s, c in m.children}}

    return node(body.core.id)


def to_yaml(body: Body) -> str:
    """The body as a body YAML file (`robotctl inspect`, `learn` and every other command read it)."""
    return yaml.safe_dump({"id": body.name, "body": tree_of(body)}, sort_keys=False)


class _Checker:
    """Whether a tree is a body: it loads, has at most MAX_HINGES hinges, and builds in the module set."""

    def __init__(self, modules: str | None) -> None:
        self.modules = load_module_set(modules)

    def valid(self, tree: Tree) -> bool:
        if _hinges(tree) > MAX_HINGES:
            return False
        try:
            build_geometry(_body(tree, "candidate"), self.modules)
        except BodyError:
            return False
        return True


def _body(tree: Tree, name: str) -> Body:
    return body_from_document({"id": name, "body": tree}, source=name, name=name)


def _modules(tree: Tree) -> list[Tree]:
    return [tree] + [m for child in tree["children"].values() for m in _modules(child)]


def _hung(tree: Tree) -> list[tuple[Tree, int, Tree]]:
    """Every (parent, slot, module) below the core, in pre-order."""
    return [(m, slot, child) for m in _modules(tree) for slot, child in sorted(m["children"].items())]


def _rolls(tree: Tree, roll: int = 0) -> dict[str, int]:
    """Each module's roll about its chain: its orientation plus its parent's (the core's: 0)."""
    out = {tree["id"]: roll}
    for child in tree["children"].values():
        out |= _rolls(child, roll + child["orientation"])
    return out


def _within(module: Tree, part: Tree) -> bool:
    return any(module is m for m in _modules(part))


def _hinges(tree: Tree) -> int:
    return sum(MODULE_TYPES[m["type"]] == HINGE for m in _modules(tree))


def _rename(part: Tree, taken: set[str]) -> None:
    """The part's ids, each suffixed with `_b` (again if need be) where the rest of the body already has it."""
    for m in _modules(part):
        while m["id"] in taken:
            m["id"] += "_b"
        taken.add(m["id"])
