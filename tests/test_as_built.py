"""The robot as built, in the simulator (`sim.as_built`): a seeded draw of a hand-assembled robot that an
evaluation can run instead of the nominal one, as the virtual lab runs its robots."""

from pathlib import Path

import pytest

from robotctl.core.body import load_body
from robotctl.core.controller import load_controller
from robotctl.core.geometry import build_geometry
from robotctl.core.modules import load_module_set
from robotctl.sim.as_built import GAPS, NONE, AsBuilt, RobotTruth, ServoTruth
from robotctl.sim.simulator import evaluate

GAIT = load_controller(Path(__file__).resolve().parent.parent / "examples" / "spider9-forward.json")
SPIDER9 = load_body("spider9")
LINKS = len(build_geometry(SPIDER9, load_module_set(None)).links)


def fitness(as_built=None, seed=0) -> float:
    return evaluate(SPIDER9, GAIT, duration=8.0, seed=seed, as_built=as_built).score.fitness


def test_a_robot_as_built_is_the_same_robot_for_the_same_seed_and_another_for_another():
    gap = GAPS["default"].after_wizard()
    one, again, other = (AsBuilt.draw(8, LINKS, gap, seed) for seed in ([7, 0], [7, 0], [7, 1]))
    assert one == again and one.truth != other.truth
    assert fitness(one) == fitness(again)  # deterministic, to the bit
    assert fitness(one) != fitness(other) and fitness(one) != fitness()


def test_after_the_servo_wizard_no_servo_is_flipped_and_each_neutral_is_off_by_a_few_microseconds():
    truth = AsBuilt.draw(8, LINKS, GAPS["default"].after_wizard(residual_us=7.0), 3).truth
    assert all(s.direction == 1 and abs(s.neutral_error_us) <= 7.0 for s in truth.servos)
    assert any(
        s.direction == -1 for s in AsBuilt.draw(8, LINKS, GAPS["default"], 3).truth.servos
    )  # uncalibrated: flips


def test_the_robot_as_specified_walks_as_the_nominal_one():
    exact = AsBuilt.draw(8, LINKS, NONE, 0)
    assert exact.truth == RobotTruth((ServoTruth(),) * 8, 1.0, ())
    assert fitness(exact) == pytest.approx(fitness(), rel=1e-6)  # pulses and back: rounding only


def test_a_flipped_servo_in_the_simulator_breaks_the_gait_as_on_the_robot():
    servos = [ServoTruth()] * 8
    servos[1] = ServoTruth(direction=-1)
    flipped = AsBuilt(NONE, RobotTruth(tuple(servos)), AsBuilt.draw(8, LINKS, NONE, 0).mappings)
    assert abs(fitness(flipped) - fitness()) > 0.1 * abs(fitness())
