"""Body loading, hinge order, grid cells and the validation errors of `robotctl.core.body`."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest
import yaml

from robotctl.core.body import (
    BRICK,
    CORE,
    HINGE,
    SUITE,
    BodyError,
    load_body,
    parse_body,
    suite_path,
)

# Hinge counts of the nine suite robots (the oscillator column of the paper's Table 2).
HINGE_COUNTS = {
    "spider9": 8,
    "spider13": 12,
    "spider17": 16,
    "gecko7": 6,
    "gecko12": 11,
    "gecko17": 16,
    "babyA": 8,
    "babyB": 10,
    "babyC": 16,
}

# The reference README's grid rule, written out independently of the code under test.
TURN = {0: 2, 1: 0, 2: 3, 3: 1}  # slot -> turn: 0 -> S(2), 1 -> N(0), 2 -> E(3), 3 -> W(1)
STEPS = {0: (1, 0), 1: (0, -1), 2: (-1, 0), 3: (0, 1)}  # N, W, S, E


def reference_walk(text: str) -> list[tuple[str, str, tuple[int, int]]]:
    """(id, type, cell) of every module, depth-first pre-order with children by ascending slot."""
    out = []

    def visit(node, direction, cell):
        out.append((str(node["id"]), node["type"], cell))
        children = node.get("children") or {}
        for slot in sorted(children, key=int):
            d = (direction + TURN[int(slot)]) % 4
            visit(children[slot], d, (cell[0] + STEPS[d][0], cell[1] + STEPS[d][1]))

    visit(yaml.safe_load(text)["body"], 0, (0, 0))
    return out


def write(tmp_path: Path, text: str, name: str = "robot.yaml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def load_error(tmp_path: Path, text: str, name: str = "bad_robot.yaml") -> tuple[str, Path]:
    path = write(tmp_path, text, name)
    with pytest.raises(BodyError) as info:
        load_body(path)
    return str(info.value), path


# --- loading -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", SUITE)
def test_suite_robot_loads_by_name(name):
    body = load_body(name)
    assert body.name == name
    assert name in body.source
    assert body.core is body.modules[0]
    assert body.core.kind == CORE and body.core.parent is None and body.core.cell == (0, 0)
    assert len(body.hinges) == HINGE_COUNTS[name]
    assert all(m.kind in (CORE, BRICK, HINGE) for m in body.modules)
    assert len({m.id for m in body.modules}) == len(body.modules)
    assert len({m.cell for m in body.modules}) == len(body.modules)


def test_suite_is_the_nine_robots():
    assert set(SUITE) == set(HINGE_COUNTS)
    for name in SUITE:
        assert suite_path(name).is_file()


@pytest.mark.parametrize("as_string", [False, True])
def test_load_by_yaml_path(tmp_path, as_string):
    path = tmp_path / "my_spider.yaml"
    path.write_text(suite_path("spider9").read_text())
    body = load_body(str(path) if as_string else path)
    builtin = load_body("spider9")
    assert body.name == "my_spider"
    assert body.source == str(path)
    assert body.modules == builtin.modules


@pytest.mark.parametrize("name", SUITE)
def test_modules_and_cells_follow_the_reference_rule(name):
    text = suite_path(name).read_text()
    body = load_body(name)
    expected = reference_walk(text)
    assert [(m.id, m.type_name, m.cell) for m in body.modules] == expected
    assert [m.id for m in body.hinges] == [i for i, t, _ in expected if t == "ActiveHinge"]


def test_parent_child_links_are_consistent():
    body = load_body("gecko12")
    for m in body.modules[1:]:
        parent = body.module(m.parent)
        assert (m.slot, m.id) in parent.children
        # one cell from the parent
        assert abs(m.cell[0] - parent.cell[0]) + abs(m.cell[1] - parent.cell[1]) == 1
    for m in body.modules:
        assert [s for s, _ in m.children] == sorted(s for s, _ in m.children)


# --- hinge order ---------------------------------------------------------------------------------------

ORDERED = """
body:
  id: Core
  type: Core
  children:
    0:
      id: H0
      type: ActiveHinge
      children:
        1:
          id: B0
          type: FixedBrick
          children:
            1: {id: H0a, type: ActiveHinge}
            2: {id: H0b, type: ActiveHinge}
            3: {id: H0c, type: ActiveHinge}
    1: {id: H1, type: ActiveHinge, orientation: 90}
    2:
      id: B2
      type: FixedBrick
      children:
        2: {id: H2b, type: ActiveHinge}
        3: {id: H2c, type: ActiveHinge}
    3: {id: H3, type: ActiveHinge}
"""

# The same tree with every children map (and the module fields) in a different key order.
SHUFFLED = """
body:
  children:
    3: {type: ActiveHinge, id: H3}
    "1": {orientation: 90, type: ActiveHinge, id: H1}
    2:
      children:
        3: {id: H2c, type: ActiveHinge}
        2: {id: H2b, type: ActiveHinge}
      type: FixedBrick
      id: B2
    0:
      children:
        1:
          children:
            3: {id: H0c, type: ActiveHinge}
            1: {id: H0a, type: ActiveHinge}
            2: {id: H0b, type: ActiveHinge}
          type: FixedBrick
          id: B0
      type: ActiveHinge
      id: H0
  type: Core
  id: Core
"""

EXPECTED_HINGES = ["H0", "H0a", "H0b", "H0c", "H1", "H2b", "H2c", "H3"]
EXPECTED_MODULES = ["Core", "H0", "B0", "H0a", "H0b", "H0c", "H1", "B2", "H2b", "H2c", "H3"]


def test_hinge_order_is_preorder_by_ascending_slot():
    body = parse_body(textwrap.dedent(ORDERED))
    assert [m.id for m in body.modules] == EXPECTED_MODULES
    assert [m.id for m in body.hinges] == EXPECTED_HINGES


def test_hinge_order_does_not_depend_on_key_order(tmp_path):
    ordered = load_body(write(tmp_path, ORDERED, "ordered.yaml"))
    shuffled = load_body(write(tmp_path, SHUFFLED, "shuffled.yaml"))
    assert [m.id for m in shuffled.hinges] == EXPECTED_HINGES
    assert [m.id for m in shuffled.modules] == EXPECTED_MODULES
    assert [(m.id, m.cell, m.slot, m.children) for m in shuffled.modules] == [
        (m.id, m.cell, m.slot, m.children) for m in ordered.modules
    ]


def test_suite_robot_with_reversed_keys_keeps_its_hinge_order():
    def reverse(node):
        if isinstance(node, dict):
            return {k: reverse(node[k]) for k in reversed(list(node))}
        return node

    text = suite_path("babyC").read_text()
    document = yaml.safe_load(text)
    reversed_text = yaml.safe_dump(reverse(document), sort_keys=False)
    assert reversed_text != yaml.safe_dump(document, sort_keys=False)
    original = parse_body(text)
    shuffled = parse_body(reversed_text)
    assert [(m.id, m.cell) for m in shuffled.hinges] == [(m.id, m.cell) for m in original.hinges]


# --- grid cells ----------------------------------------------------------------------------------------


def test_spider9_grid_cells_by_hand():
    body = load_body("spider9")
    cells = {m.id: m.cell for m in body.modules}
    # Core slot 0 is "back": heading S, step (-1, 0). A hinge keeps the heading through its slot 1.
    assert cells["Core"] == (0, 0)
    assert cells["Leg00Joint"] == (-1, 0)
    assert cells["Leg00"] == (-2, 0)
    assert cells["Leg01Joint"] == (-3, 0)
    assert cells["Leg01"] == (-4, 0)
    # slot 1 = N (+1, 0), slot 2 = E (0, +1), slot 3 = W (0, -1)
    assert cells["Leg10Joint"] == (1, 0)
    assert cells["Leg11Joint"] == (3, 0)
    assert cells["Leg20Joint"] == (0, 1)
    assert cells["Leg21Joint"] == (0, 3)
    assert cells["Leg30Joint"] == (0, -1)
    assert cells["Leg31Joint"] == (0, -3)
    assert [m.id for m in body.hinges] == [
        "Leg00Joint",
        "Leg01Joint",
        "Leg10Joint",
        "Leg11Joint",
        "Leg20Joint",
        "Leg21Joint",
        "Leg30Joint",
        "Leg31Joint",
    ]


def test_turns_accumulate_along_a_chain():
    # Core -slot 1 (N)-> B1 -slot 2 (N+E = E)-> B2 -slot 2 (E+E = S)-> H ; orientation never enters.
    body = parse_body(
        textwrap.dedent("""
        body:
          id: Core
          type: Core
          children:
            1:
              id: B1
              type: FixedBrick
              orientation: 90
              children:
                2:
                  id: B2
                  type: FixedBrick
                  orientation: -90
                  children:
                    2: {id: H, type: ActiveHinge, orientation: 180}
        """)
    )
    cells = {m.id: (m.cell, m.direction) for m in body.modules}
    assert cells["B1"] == ((1, 0), 0)
    assert cells["B2"] == ((1, 1), 3)
    assert cells["H"] == ((0, 1), 2)


# --- validation errors ---------------------------------------------------------------------------------


def test_unknown_module_type(tmp_path):
    message, path = load_error(
        tmp_path,
        """
        body:
          id: Core
          type: Core
          children:
            0: {id: H, type: ActiveHinge}
            1: {id: Mystery, type: Wheel}
        """,
    )
    assert str(path) in message
    assert "'Mystery'" in message
    assert "field 'type'" in message
    assert "Wheel" in message


@pytest.mark.parametrize(
    "parent_type, slot",
    [("FixedBrick", 0), ("FixedBrick", 4), ("ActiveHinge", 2), ("ActiveHinge", 0), ("FixedBrick", "x")],
)
def test_slot_the_parent_does_not_have(tmp_path, parent_type, slot):
    message, path = load_error(
        tmp_path,
        f"""
        body:
          id: Core
          type: Core
          children:
            1:
              id: Parent
              type: {parent_type}
              children:
                {slot}: {{id: Child, type: ActiveHinge}}
        """,
    )
    assert str(path) in message
    assert "'Parent'" in message
    assert "field 'children'" in message
    assert f"slot {slot!r}" in message


def test_core_slot_out_of_range(tmp_path):
    message, path = load_error(
        tmp_path,
        """
        body:
          id: Core
          type: Core
          children:
            4: {id: H, type: ActiveHinge}
        """,
    )
    assert str(path) in message and "'Core'" in message and "field 'children'" in message


def test_duplicate_ids(tmp_path):
    message, path = load_error(
        tmp_path,
        """
        body:
          id: Core
          type: Core
          children:
            0: {id: Twin, type: ActiveHinge}
            1: {id: Twin, type: ActiveHinge}
        """,
    )
    assert str(path) in message
    assert "'Twin'" in message
    assert "field 'id'" in message
    assert "duplicate" in message


def test_duplicate_of_the_core_id(tmp_path):
    message, path = load_error(
        tmp_path,
        """
        body:
          id: Core
          type: Core
          children:
            0: {id: Core, type: ActiveHinge}
        """,
    )
    assert str(path) in message and "'Core'" in message and "field 'id'" in message


@pytest.mark.parametrize("orientation", [45, 30.5, "ninety"])
def test_orientation_not_a_multiple_of_90(tmp_path, orientation):
    message, path = load_error(
        tmp_path,
        f"""
        body:
          id: Core
          type: Core
          children:
            0: {{id: Bent, type: ActiveHinge, orientation: {orientation}}}
        """,
    )
    assert str(path) in message
    assert "'Bent'" in message
    assert "field 'orientation'" in message
    assert str(orientation) in message


@pytest.mark.parametrize("orientation", [0, 90, -90, 180, 270, 90.0])
def test_right_angle_orientations_are_accepted(orientation):
    body = parse_body(
        f"body: {{id: C, type: Core, children: {{0: {{id: H, type: ActiveHinge, orientation: {orientation}}}}}}}"
    )
    assert body.module("H").orientation == int(orientation)


def test_loop_of_bricks_around_the_core_collides_on_the_grid(tmp_path):
    # N -> E -> S -> W: the fourth brick of the loop comes back to the core's cell (0, 0).
    message, path = load_error(
        tmp_path,
        """
        body:
          id: Core
          type: Core
          children:
            0: {id: H, type: ActiveHinge}
            1:
              id: B1
              type: FixedBrick
              children:
                2:
                  id: B2
                  type: FixedBrick
                  children:
                    2:
                      id: B3
                      type: FixedBrick
                      children:
                        2: {id: B4, type: FixedBrick}
        """,
    )
    assert str(path) in message
    assert "'B4'" in message
    assert "'Core'" in message
    assert "(0, 0)" in message


def test_two_chains_meeting_on_one_cell_names_both(tmp_path):
    message, path = load_error(
        tmp_path,
        """
        body:
          id: Core
          type: Core
          children:
            1:
              id: North
              type: FixedBrick
              children:
                2: {id: NorthEast, type: ActiveHinge}
            2:
              id: East
              type: FixedBrick
              children:
                3: {id: EastNorth, type: ActiveHinge}
        """,
    )
    assert str(path) in message
    assert "'EastNorth'" in message and "'NorthEast'" in message
    assert "(1, 1)" in message


def test_body_without_hinges(tmp_path):
    message, path = load_error(
        tmp_path,
        """
        body:
          id: Core
          type: Core
          children:
            1: {id: B, type: FixedBrick}
        """,
    )
    assert str(path) in message
    assert "ActiveHinge" in message


def test_malformed_yaml_names_the_line(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("body:\n  id: Core\n  type: Core\n   children: {}\n")
    with pytest.raises(BodyError) as info:
        load_body(path)
    message = str(info.value)
    assert str(path) in message
    assert "malformed YAML" in message
    assert "line 4" in message


def test_malformed_yaml_unclosed_flow_mapping():
    with pytest.raises(BodyError) as info:
        parse_body("body:\n  id: Core\n  type: Core\n  children: {0: {id: H, type: ActiveHinge}\n", source="s.yaml")
    assert "s.yaml" in str(info.value) and "line " in str(info.value)


def test_missing_file(tmp_path):
    path = tmp_path / "does_not_exist.yaml"
    with pytest.raises(BodyError) as info:
        load_body(path)
    assert str(path) in str(info.value)


def test_unknown_suite_name():
    with pytest.raises(BodyError) as info:
        load_body("spider10")
    assert "spider10" in str(info.value)
    assert "spider9" in str(info.value)  # lists the suite


def test_root_not_a_core(tmp_path):
    message, path = load_error(
        tmp_path,
        """
        body:
          id: Root
          type: FixedBrick
          children:
            1: {id: H, type: ActiveHinge}
        """,
    )
    assert str(path) in message
    assert "'Root'" in message
    assert "field 'type'" in message
    assert "Core" in message


def test_core_below_the_root(tmp_path):
    message, path = load_error(
        tmp_path,
        """
        body:
          id: Core
          type: Core
          children:
            1: {id: Core2, type: CoreComponent}
        """,
    )
    assert str(path) in message and "'Core2'" in message and "field 'type'" in message


@pytest.mark.parametrize("text", ["[1, 2, 3]", "id: x\n", "body: 5\n", ""])
def test_no_body_tree(text):
    with pytest.raises(BodyError) as info:
        parse_body(text, source="empty.yaml")
    assert "empty.yaml" in str(info.value) and "'body'" in str(info.value)


def test_missing_id(tmp_path):
    message, path = load_error(
        tmp_path,
        """
        body:
          id: Core
          type: Core
          children:
            2: {type: ActiveHinge}
        """,
    )
    assert str(path) in message and "'Core'" in message and "field 'id'" in message


def test_same_slot_written_as_int_and_string_is_a_body_error():
    # YAML keys 1 and "1" are two different keys but the same slot: two children on one slot.
    # This must be a BodyError (file, module, field), not a crash inside the loader.
    text = textwrap.dedent("""
        body:
          id: Core
          type: Core
          children:
            1: {id: First, type: ActiveHinge}
            "1": {id: Second, type: ActiveHinge}
        """)
    with pytest.raises(BodyError) as info:
        parse_body(text, source="twice.yaml")
    assert "twice.yaml" in str(info.value)
    assert "'Core'" in str(info.value) or "'Second'" in str(info.value) or "'First'" in str(info.value)
