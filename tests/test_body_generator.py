"""Newborn bodies (`core.body_generator`, `robotctl body random|cross`): valid over 1,000 seeds, deterministic,
and a child made of its parents' parts."""

from __future__ import annotations

import copy
import json
import re

import numpy as np
import pytest
from click.testing import CliRunner

from robotctl.core import body_generator
from robotctl.core.body import SUITE, load_body, parse_body
from robotctl.core.body_generator import MAX_HINGES, MODULES, cross, random_body, to_yaml, tree_of
from robotctl.core.controller import Controller
from robotctl.core.errors import BodyError
from robotctl.core.geometry import build_geometry
from robotctl.core.modules import load_module_set
from robotctl.core.topology import topology
from robotctl.host.cli import cli


def rolls(body) -> dict[str, int]:
    """Each module's roll about its chain, normalized to [0, 360)."""
    out = {body.core.id: 0}
    for m in body.modules[1:]:
        out[m.id] = (out[m.parent] + m.orientation) % 360
    return out


def check_valid(body, modules: str = "v1") -> None:
    """What every newborn body must be: it loads from its own file and builds in the module set it was made for
    without overlap, 1..MAX_HINGES hinges, bricks flat and hinge axes vertical or horizontal (nothing into the
    floor)."""
    again = parse_body(to_yaml(body), source=body.name, name=body.name)
    assert again.modules == body.modules
    build_geometry(body, load_module_set(modules))
    assert 1 <= len(body.hinges) <= MAX_HINGES
    roll = rolls(body)
    assert all(roll[m.id] == 0 for m in body.bricks) and all(roll[m.id] in (0, 90, 180, 270) for m in body.hinges)


def test_a_thousand_random_bodies_are_all_valid_and_vary():
    sizes, hinges = [], []
    for seed in range(1000):
        body = random_body(seed)
        check_valid(body)
        sizes.append(len(body.modules))
        hinges.append(len(body.hinges))
    assert MODULES[0] <= min(sizes) and max(sizes) <= MODULES[1]
    assert max(sizes) - min(sizes) >= 15 and len(set(hinges)) >= 10  # sizes and limb layouts, not one shape
    assert max(hinges) == MAX_HINGES
    for seed in range(20):  # made for the paper-era modules, valid in them
        check_valid(random_body(seed, modules="revolve2019"), "revolve2019")


def test_a_seed_gives_the_same_body_and_another_seed_another():
    assert to_yaml(random_body(7)) == to_yaml(random_body(7))
    assert len({to_yaml(random_body(seed, name="b")) for seed in range(20)}) == 20
    a, b = load_body("spider9"), load_body("gecko12")
    assert to_yaml(cross(a, b, 3)) == to_yaml(cross(a, b, 3))


def subtrees(tree) -> list:
    return [tree] + [s for child in tree["children"].values() for s in subtrees(child)]


def plain(tree, root: bool = True) -> dict:
    """A subtree's shape: ids without the `_b` suffixes a child gives B's part, and without its first module's
    orientation (set anew where the part is hung)."""
    out = {"id": re.sub(r"(_b)+$", "", tree["id"]), "type": tree["type"]}
    out |= {} if root else {"orientation": tree.get("orientation", 0)}
    return out | {"children": {slot: plain(c, root=False) for slot, c in tree["children"].items()}}


def without(tree, parent_id: str, slot: int) -> dict:
    """The tree with the subtree hung from `parent_id`'s `slot` taken off."""
    tree = copy.deepcopy(tree)
    next(s for s in subtrees(tree) if s["id"] == parent_id)["children"].pop(slot)
    return tree


def test_a_child_is_one_parent_with_a_subtree_of_the_other():
    parents = [load_body(name) for name in SUITE] + [random_body(seed) for seed in range(4)]
    rng = np.random.default_rng(0)
    for k in range(60):
        a, b = (parents[i] for i in rng.choice(len(parents), 2, replace=False))
        child = cross(a, b, k)
        check_valid(child)
        tree, tree_a = tree_of(child), tree_of(a)
        b_parts = [plain(s) for s in subtrees(tree_of(b))[1:]]
        hung = [(m["id"], slot) for m in subtrees(tree_a) for slot in m["children"]]
        assert any(
            without(tree, parent, slot) == without(tree_a, parent, slot)  # A's part as it was
            and plain(next(s for s in subtrees(tree) if s["id"] == parent)["children"][slot]) in b_parts  # B's
            for parent, slot in hung
        ), f"{a.name} x {b.name}, seed {k}"


def test_parents_with_no_valid_child_are_refused_in_one_line(monkeypatch):
    monkeypatch.setattr(body_generator, "MAX_HINGES", 0)  # every child has too many hinges
    with pytest.raises(BodyError, match=r"spider9 x gecko7: no valid child in 50 exchanges .* try another seed"):
        cross(load_body("spider9"), load_body("gecko7"), 0)


def test_a_newborn_body_walks_in_the_simulator():
    from robotctl.sim.simulator import evaluate

    for seed in range(3):
        body = random_body(seed)
        topo = topology(body)
        weights = np.random.default_rng(seed).uniform(-1.5, 1.5, topo.n_weights)
        controller = Controller(topo, weights, 0.0, load_module_set(None).hinge.range_rad)
        run = evaluate(body, controller, duration=3.0)  # the simulator's safety checks raise for a broken body
        assert np.ptp(run.trajectory.x) + np.ptp(run.trajectory.y) > 0  # it moved


def test_body_random_and_cross_write_files_the_other_commands_read(tmp_path):
    runner = CliRunner()
    kid = tmp_path / "kid.yaml"
    made = runner.invoke(cli, ["body", "random", "-o", str(kid), "--seed", "4", "--json"])
    assert made.exit_code == 0, made.output
    assert json.loads(made.stdout)["hinges"] == len(load_body(kid).hinges)
    child = tmp_path / "child.yaml"
    crossed = runner.invoke(cli, ["body", "cross", "spider9", str(kid), "-o", str(child), "--seed", "1"])
    assert crossed.exit_code == 0 and "hinges" in crossed.output
    assert runner.invoke(cli, ["inspect", str(child)]).exit_code == 0


@pytest.mark.parametrize(
    "args, message",
    [
        (["body", "random", "-o", "x.yaml", "--seed", "-1"], "-1 is not in the range x>=0"),
        (["body", "random"], "Missing option '--output'"),
        (["body", "cross", "spider9", "nothere.yaml", "-o", "c.yaml"], "nothere.yaml: no such body file"),
        (["body", "random", "-o", "x.yaml", "--modules", "v9"], "'v9' is not one of"),
    ],
)
def test_body_commands_refuse_bad_input(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(cli, args)
    assert result.exit_code != 0 and message in result.output and not list(tmp_path.iterdir())
