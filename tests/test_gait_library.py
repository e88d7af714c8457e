"""The shipped gaits (examples/gaits/BODY/DIRECTION.json, scripts/gait_library.py): each one uploads to its body
as a person would (the file checks against the body, for the direction its name says), says truly whether it met
both of the issue's goals (the bar against the paper's BO, and KEPT of its fitness on every validation robot), and
the simulator still gives the fitness the library recorded for it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from robotctl.core.body import load_body
from robotctl.core.controller import load_controller
from robotctl.core.topology import topology
from robotctl.sim.simulator import evaluate

GAITS = sorted((Path(__file__).resolve().parent.parent / "examples" / "gaits").glob("*/*.json"))
BAR = 0.85  # the issue's: a shipped gait's nominal fitness >= 0.85 of the paper's BO at 300 evaluations
KEPT = 0.85  # of it on every validation robot (the lab's goal is 0.8)


def test_the_library_holds_gaits():
    assert len(GAITS) >= 5


@pytest.mark.parametrize("path", GAITS, ids=lambda p: f"{p.parent.name}{p.stem}")
def test_a_shipped_gait_is_for_its_body_and_direction(path: Path):
    controller = load_controller(path)
    controller.check_body(topology(load_body(path.parent.name)), str(path))
    assert controller.body_name == path.parent.name
    assert controller.direction_deg == float(path.stem)
    provenance = controller.provenance
    assert set(provenance["validation_fitness"]) == {"default", "worse-servos", "worse-floor"}
    robots = [f for gap in provenance["validation_fitness"].values() for f in gap]
    assert len(robots) == 8 and provenance["sim_fitness"] > 0 and provenance["bo300_fitness"] > 0
    both = (
        provenance["sim_fitness"] >= BAR * provenance["bo300_fitness"]
        and min(robots) >= KEPT * provenance["sim_fitness"]
    )
    assert provenance["chosen_by"].startswith("scripts/gait_library.py: nominal >=") == both, provenance["chosen_by"]


@pytest.mark.parametrize("path", GAITS, ids=lambda p: f"{p.parent.name}{p.stem}")
def test_a_shipped_gait_walks_as_recorded(path: Path):
    """60 s nominally: the fitness the library chose it by (the simulator deterministic, its settings unchanged)."""
    controller = load_controller(path)
    fitness = evaluate(load_body(path.parent.name), controller, duration=60.0).score.fitness
    assert math.isclose(fitness, controller.provenance["sim_fitness"], rel_tol=1e-6), json.dumps(controller.provenance)
