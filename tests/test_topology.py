"""CPG topology of `robotctl.core.topology`: Table 2, the neighbour rule, the weight layout, the fingerprint."""

from __future__ import annotations

import re
import textwrap

import pytest
import yaml

from robotctl.core.body import SUITE, load_body, parse_body, suite_path
from robotctl.core.topology import topology

# Table 2 of the paper: (oscillators, couplings, weights).
TABLE_2 = {
    "spider9": (8, 10, 18),
    "spider13": (12, 14, 26),
    "spider17": (16, 18, 34),
    "gecko7": (6, 7, 13),
    "gecko12": (11, 12, 23),
    "gecko17": (16, 17, 33),
    "babyA": (8, 8, 16),
    "babyB": (10, 12, 22),
    "babyC": (16, 16, 32),
}

# spider9's hinge cells in hinge order, computed by hand from the grid rule.
SPIDER9_CELLS = [
    ("Leg00Joint", (-1, 0)),
    ("Leg01Joint", (-3, 0)),
    ("Leg10Joint", (1, 0)),
    ("Leg11Joint", (3, 0)),
    ("Leg20Joint", (0, 1)),
    ("Leg21Joint", (0, 3)),
    ("Leg30Joint", (0, -1)),
    ("Leg31Joint", (0, -3)),
]
# Every hip with every other hip (one diagonal or two straight) and each hip with its own knee.
SPIDER9_COUPLINGS = [(0, 1), (0, 2), (0, 4), (0, 6), (2, 3), (2, 4), (2, 6), (4, 5), (4, 6), (6, 7)]


def neighbours(cells):
    return [
        (i, j)
        for i in range(len(cells))
        for j in range(i + 1, len(cells))
        if abs(cells[i][0] - cells[j][0]) + abs(cells[i][1] - cells[j][1]) == 2
    ]


@pytest.mark.parametrize("name", SUITE)
def test_table_2(name):
    top = topology(load_body(name))
    assert (len(top.oscillators), len(top.couplings), top.n_weights) == TABLE_2[name]
    assert top.body_name == name


def test_table_2_covers_the_suite():
    assert set(TABLE_2) == set(SUITE)


def test_spider9_oscillators():
    top = topology(load_body("spider9"))
    assert [(o.hinge_id, o.cell) for o in top.oscillators] == SPIDER9_CELLS
    assert [o.output for o in top.oscillators] == list(range(8))


def test_spider9_couplings_follow_the_neighbour_rule():
    top = topology(load_body("spider9"))
    assert list(top.couplings) == neighbours([cell for _, cell in SPIDER9_CELLS])
    assert list(top.couplings) == SPIDER9_COUPLINGS


@pytest.mark.parametrize("name", SUITE)
def test_couplings_are_the_neighbour_rule_for_every_robot(name):
    body = load_body(name)
    top = topology(body)
    assert list(top.couplings) == neighbours([h.cell for h in body.hinges])


@pytest.mark.parametrize("name", SUITE)
def test_couplings_are_sorted_pairs(name):
    couplings = list(topology(load_body(name)).couplings)
    assert all(i < j for i, j in couplings)
    assert couplings == sorted(couplings)
    assert len(set(couplings)) == len(couplings)
    n = len(load_body(name).hinges)
    assert all(0 <= i < n and 0 <= j < n for i, j in couplings)


def test_straight_and_diagonal_neighbours_couple_but_adjacent_and_far_do_not():
    body = parse_body(
        textwrap.dedent("""
        body:
          id: Core
          type: Core
          children:
            1:
              id: A
              type: ActiveHinge
              children:
                1:
                  id: B
                  type: ActiveHinge
                  children:
                    1:
                      id: Brick
                      type: FixedBrick
                      children:
                        1: {id: C, type: ActiveHinge}
            2: {id: D, type: ActiveHinge}
        """)
    )
    top = topology(body)
    cells = {o.hinge_id: o.cell for o in top.oscillators}
    assert cells == {"A": (1, 0), "B": (2, 0), "C": (4, 0), "D": (0, 1)}
    # A-B adjacent (1): no; A-C (3): no; A-D diagonal (2): yes; B-C straight (2): yes; B-D (3), C-D (5): no.
    ids = [o.hinge_id for o in top.oscillators]
    assert ids == ["A", "B", "C", "D"]
    assert list(top.couplings) == [(0, 3), (1, 2)]


@pytest.mark.parametrize("name", ["spider9", "gecko12", "babyC"])
def test_weight_names(name):
    top = topology(load_body(name))
    names = top.weight_names()
    assert len(names) == top.n_weights
    assert len(set(names)) == len(names)
    assert names == topology(load_body(name)).weight_names()  # deterministic
    ids = [o.hinge_id for o in top.oscillators]
    assert names[: len(ids)] == [f"osc:{i}" for i in ids]
    assert names[len(ids) :] == [f"coupling:{ids[i]}->{ids[j]}" for i, j in top.couplings]


def test_spider9_weight_names_literal():
    names = topology(load_body("spider9")).weight_names()
    assert names[0] == "osc:Leg00Joint"
    assert names[7] == "osc:Leg31Joint"
    assert names[8] == "coupling:Leg00Joint->Leg01Joint"
    assert names[-1] == "coupling:Leg30Joint->Leg31Joint"


@pytest.mark.parametrize("name", ["spider9", "gecko7", "babyB"])
def test_weight_coordinates(name):
    top = topology(load_body(name))
    coords = top.weight_coordinates()
    n = len(top.oscillators)
    assert len(coords) == top.n_weights
    assert all(len(c) == 6 for c in coords)
    for o, c in zip(top.oscillators, coords[:n]):
        # w_xy: from the x-neuron (z = +1) to the y-neuron (z = -1) of the same oscillator
        assert c == (o.cell[0], o.cell[1], 1, o.cell[0], o.cell[1], -1)
    for (i, j), c in zip(top.couplings, coords[n:]):
        a, b = top.oscillators[i].cell, top.oscillators[j].cell
        # w_ij: x-neuron of i to x-neuron of j
        assert c == (a[0], a[1], 1, b[0], b[1], 1)


def test_spider9_first_coupling_coordinate():
    coords = topology(load_body("spider9")).weight_coordinates()
    assert coords[0] == (-1, 0, 1, -1, 0, -1)
    assert coords[8] == (-1, 0, 1, -3, 0, 1)  # Leg00Joint -> Leg01Joint


# --- fingerprint ---------------------------------------------------------------------------------------


def test_fingerprint_format_and_stability():
    a = topology(load_body("spider9")).fingerprint
    b = topology(load_body("spider9")).fingerprint
    assert a == b
    assert re.fullmatch(r"sha256:[0-9a-f]{16}", a)


def test_fingerprints_differ_across_the_suite():
    prints = {topology(load_body(name)).fingerprint for name in SUITE}
    assert len(prints) == len(SUITE)


def test_fingerprint_ignores_the_body_name_and_source(tmp_path):
    path = tmp_path / "renamed.yaml"
    path.write_text(suite_path("spider9").read_text())
    assert topology(load_body(path)).fingerprint == topology(load_body("spider9")).fingerprint


def test_fingerprint_changes_with_a_hinge_id():
    text = suite_path("spider9").read_text()
    renamed = parse_body(text.replace("Leg21Joint", "Leg21Hinge"))
    original = parse_body(text)
    assert topology(renamed).couplings == topology(original).couplings
    assert topology(renamed).fingerprint != topology(original).fingerprint


def test_fingerprint_changes_with_the_couplings():
    near = parse_body(
        textwrap.dedent("""
        body:
          id: Core
          type: Core
          children:
            0: {id: HA, type: ActiveHinge}
            1: {id: HB, type: ActiveHinge}
        """)
    )
    far = parse_body(
        textwrap.dedent("""
        body:
          id: Core
          type: Core
          children:
            0: {id: HA, type: ActiveHinge}
            1:
              id: Spacer
              type: FixedBrick
              children:
                1: {id: HB, type: ActiveHinge}
        """)
    )
    t_near, t_far = topology(near), topology(far)
    assert [o.hinge_id for o in t_near.oscillators] == [o.hinge_id for o in t_far.oscillators]
    assert t_near.couplings == ((0, 1),) and t_far.couplings == ()
    assert t_near.fingerprint != t_far.fingerprint


def test_fingerprint_changes_with_the_hinge_order():
    # Same hinges, same couplings pattern, but swapped between slots: the output order changes.
    a = parse_body(
        "body: {id: C, type: Core, children: {0: {id: X, type: ActiveHinge}, 1: {id: Y, type: ActiveHinge}}}"
    )
    b = parse_body(
        "body: {id: C, type: Core, children: {0: {id: Y, type: ActiveHinge}, 1: {id: X, type: ActiveHinge}}}"
    )
    assert topology(a).fingerprint != topology(b).fingerprint


def test_fingerprint_does_not_depend_on_yaml_key_order():
    def reverse(node):
        if isinstance(node, dict):
            return {k: reverse(node[k]) for k in reversed(list(node))}
        return node

    for name in ("spider9", "gecko17"):
        text = suite_path(name).read_text()
        reversed_text = yaml.safe_dump(reverse(yaml.safe_load(text)), sort_keys=False)
        assert reversed_text.index("brain") < reversed_text.index("body")  # the order really changed
        assert topology(parse_body(reversed_text)).fingerprint == topology(load_body(name)).fingerprint


def test_fingerprint_changes_with_one_hinges_orientation():
    """Two bodies that differ only in how one hinge is turned move differently under the same weights: they
    must not share a fingerprint, so a controller learned on one is refused by the other's robot."""
    from robotctl.core.controller import Controller, ControllerError

    text = suite_path("spider9").read_text()
    turned = parse_body(text.replace("orientation : 90", "orientation : 0", 1), source="turned.yaml", name="spider9")
    original = topology(load_body("spider9"))
    assert [o.cell for o in topology(turned).oscillators] == [o.cell for o in original.oscillators]  # same grid
    assert topology(turned).couplings == original.couplings
    assert topology(turned).oscillators[0].axis != original.oscillators[0].axis
    assert topology(turned).fingerprint != original.fingerprint
    learned = Controller(topology(turned), [0.5] * original.n_weights, 0.0, 1.0)
    with pytest.raises(ControllerError, match="fingerprint"):
        learned.check_body(original)


def test_joint_axes_follow_the_accumulated_orientation():
    """spider9's legs: a yaw hip (vertical axis) then a pitch knee (horizontal axis), as the fact sheet says."""
    axes = [o.axis for o in topology(load_body("spider9")).oscillators]
    assert [abs(a[2]) for a in axes] == [1, 0] * 4  # hip, knee on each of the four legs
