"""kin (`sim.learners.kin`): gaits transplanted between bodies by their shared parts, as turbo's initial design;
never a body's own gaits."""

from __future__ import annotations

import numpy as np
import pytest
from support import learn_json

from robotctl.core.body import SUITE, load_body
from robotctl.core.body_generator import cross
from robotctl.core.controller import MAX_WEIGHT
from robotctl.core.cpg import cpg_matrix
from robotctl.core.topology import topology
from robotctl.sim.learners import make_learner
from robotctl.sim.learners.kin import MIN_SHARE, kin_design, load_bank, transplant

BANK = load_bank()


def gait(body: str, direction: float):
    return next(g for g in BANK if g.body == body and g.direction == direction)


def test_the_bank_holds_every_suite_body_and_direction_and_a_gait_goes_home_unchanged():
    assert {(g.body, g.direction) for g in BANK} == {(b, d) for b in SUITE for d in (40.0, 20.0, 0.0, -20.0, -40.0)}
    home = gait("spider9", 0.0)
    weights, share = transplant(home, topology(load_body("spider9")))
    assert share == 1.0 and np.array_equal(weights, home.weights)


def test_a_transplant_carries_the_shared_parts_cpg_whole_and_leaves_the_rest_still():
    """spider9's hinges all sit where spider13's inner ones do: on them spider13's CPG is spider9's (the system
    matrix, an independent reading of the weight layout and its signs); its outer hinges are still, uncoupled."""
    source, target = gait("spider9", 20.0), topology(load_body("spider13"))
    weights, share = transplant(source, target)
    assert share == pytest.approx(8 / 12)
    position = {part: i for i, part in enumerate(source.oscillators)}
    mapped = [(k, position[(o.cell, o.axis)]) for k, o in enumerate(target.oscillators) if (o.cell, o.axis) in position]
    a_target = cpg_matrix(len(target.oscillators), target.couplings, weights)
    a_source = cpg_matrix(len(source.oscillators), source.couplings, source.weights)
    n, m = len(target.oscillators), len(source.oscillators)
    rows = [k for k, _ in mapped] + [n + k for k, _ in mapped]
    cols = [j for _, j in mapped] + [m + j for _, j in mapped]
    assert np.array_equal(a_target[np.ix_(rows, rows)], a_source[np.ix_(cols, cols)])
    still = [k for k in range(n) if k not in dict(mapped)]
    assert still and all(weights[k] == 0.0 for k in still)
    assert not a_target[still].any() and not a_target[:, still].any()  # no coupling reaches them


def test_the_design_leaves_out_the_bodys_own_gaits_and_puts_the_most_shared_first():
    spider9 = topology(load_body("spider9"))
    design = kin_design(spider9, 50)
    own = {tuple((np.array(g.weights) / MAX_WEIGHT + 1) / 2) for g in BANK if g.body == "spider9"}
    assert len(design) and not own & {tuple(p) for p in design}
    shares = []
    for point in design:
        weights = (2 * point - 1) * MAX_WEIGHT
        shares.append(
            max(s for g in BANK if g.body != "spider9" for w, s in [transplant(g, spider9)] if np.allclose(w, weights))
        )
    assert min(shares) >= MIN_SHARE and shares == sorted(shares, reverse=True)
    assert len(kin_design(spider9, 3)) == 3 and np.array_equal(kin_design(spider9, 3), design[:3])


def test_a_newborn_starts_from_its_parents_gaits():
    child = cross(load_body("spider9"), load_body("gecko7"), seed=3)
    design = kin_design(topology(child), 100)
    sources = set()
    for point in design:
        weights = (2 * point - 1) * MAX_WEIGHT
        sources |= {g.body for g in BANK if np.allclose(transplant(g, topology(child))[0], weights)}
    assert "spider9" in sources  # most of the child's hinges are spider9's: its gaits fit


def test_kin_proposes_its_transplants_first_then_turbo_and_a_seed_is_a_seed():
    topo = topology(load_body("gecko12"))
    learner = make_learner("kin", topo, 0, (40.0, 0.0), initial_samples=12)
    first = learner.ask()
    prior = kin_design(topo, 12)
    assert first.shape == (12, topo.n_weights) and np.array_equal(first[: len(prior)], prior)
    assert np.array_equal(first, make_learner("kin", topo, 0, (40.0, 0.0), initial_samples=12).ask())
    turbo = make_learner("turbo", topo, 0, (40.0, 0.0), initial_samples=12).ask()
    assert not np.array_equal(first[: len(prior)], turbo[: len(prior)])


def test_kin_learns_on_the_command_line_and_resumes(tmp_path):
    def learn(db: str, evaluations: int) -> list[dict]:
        options = ("--directions", "40,-40", "--learner", "kin", "--set", "initial_samples=4")
        return learn_json(tmp_path / db, "babyC", evaluations, 3, *options)

    learn("a.sqlite", 5)
    resumed = learn("a.sqlite", 6)
    whole = learn("b.sqlite", 6)
    assert [r["fitness"] for r in resumed] == [r["fitness"] for r in whole]
    assert [r["run_id"] for r in resumed] == [r["run_id"] for r in whole]
