"""The servo model beyond the ideal position motor (`SimConfig`: torque_speed_line, deadband_rad, backlash_rad,
latency_s): each part off by default, each doing what docs/simulator.md says, and determinism with all on.

Most tests drive one joint of spider9 hung in the air (its core fixed 0.3 m up), one physics step per control
period, and read the joint after every step."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from support import random_controller

from robotctl.core.body import load_body
from robotctl.core.errors import SettingsError
from robotctl.core.geometry import build_geometry
from robotctl.core.modules import load_module_set
from robotctl.sim.simulator import SimConfig, evaluate
from robotctl.sim.world import World, pybullet

BODY = load_body("spider9")
GEOMETRY = build_geometry(BODY, load_module_set())
KINDS = GEOMETRY.joint_kinds()
HIP = next(i for i, j in enumerate(GEOMETRY.joints) if KINDS[j.hinge_id] == "yaw")  # swings the whole leg
KNEE = next(i for i, j in enumerate(GEOMETRY.joints) if KINDS[j.hinge_id] == "pitch")  # lifts the foot against gravity
STEP = 1.0 / SimConfig().physics_hz
HINGE = load_module_set().hinge
ALL_ON = SimConfig(
    torque_speed_line=True, deadband_rad=math.radians(0.5), backlash_rad=math.radians(1.0), latency_s=0.02
)


def hung(config: SimConfig) -> World:
    """spider9 with its core fixed in the air, its joints held at zero until they are still."""
    world = World(GEOMETRY, config, STEP)
    world.client.createConstraint(world.robot, -1, -1, -1, pybullet.JOINT_FIXED, [0, 0, 0], [0, 0, 0], [0, 0, 0.3])
    for _ in range(200):
        world.set_targets(np.zeros(len(world.joints)))
        world.advance()
    return world


def drive(world: World, joint: int, target: float, steps: int) -> list[tuple[float, float, float]]:
    """Command one joint and record (position, velocity, applied torque) after each physics step."""
    targets = np.zeros(len(world.joints))
    targets[joint] = target
    trace = []
    for _ in range(steps):
        world.set_targets(targets)
        world.advance()
        position, velocity, torque = world.joint_states()
        trace.append((position[joint], velocity[joint], torque[joint]))
    return trace


def test_the_servo_model_is_off_by_default():
    config = SimConfig()
    assert (config.torque_speed_line, config.deadband_rad, config.backlash_rad, config.latency_s) == (
        False,
        0.0,
        0.0,
        0.0,
    )
    world = World(GEOMETRY, config, 0.02)
    try:
        assert world.servos is None  # the ideal motor: targets straight to PyBullet, nothing per physics step
    finally:
        world.close()


def test_same_inputs_give_the_same_trajectory_with_the_servo_model_on():
    controller = random_controller("spider9", 2, 0.0)
    a = evaluate(BODY, controller, duration=4.0, config=ALL_ON)
    b = evaluate(BODY, controller, duration=4.0, config=ALL_ON)
    ideal = evaluate(BODY, controller, duration=4.0)
    assert np.array_equal(a.trajectory.x, b.trajectory.x) and np.array_equal(a.trajectory.yaw, b.trajectory.yaw)
    assert a.score.fitness == b.score.fitness
    assert not np.array_equal(a.trajectory.x, ideal.trajectory.x)  # the model did something
    assert a.score.displacement_m > 0.01


def test_latency_shifts_the_response_by_whole_physics_steps():
    ideal, late = hung(SimConfig()), hung(SimConfig(latency_s=0.04))
    try:
        now, later = drive(ideal, KNEE, 0.5, 40), drive(late, KNEE, 0.5, 48)
    finally:
        ideal.close()
        late.close()
    delay = round(0.04 / STEP)
    assert all(abs(p) < 1e-3 for p, _, _ in later[:delay])
    assert [p for p, _, _ in later[delay:]] == pytest.approx([p for p, _, _ in now], abs=1e-6)


def test_a_change_smaller_than_the_deadband_does_not_move_the_target():
    world = hung(SimConfig(deadband_rad=0.05))
    try:
        for target, expected in [(0.03, 0.0), (0.06, 0.06), (0.09, 0.06), (0.12, 0.12), (0.08, 0.12), (0.0, 0.0)]:
            position = drive(world, KNEE, target, 100)[-1][0]
            assert position == pytest.approx(expected, abs=1e-3), target
    finally:
        world.close()


def test_backlash_lets_a_loaded_joint_sag_by_half_the_play():
    """Gravity pulls the foot down (a positive knee angle lifts it): with a play of 0.1 rad the output hangs
    0.05 rad below the motor, whichever way the motor came from; without play it holds the target."""
    stiff, loose = hung(SimConfig()), hung(SimConfig(backlash_rad=0.1))
    try:
        for target in (0.3, 0.0, -0.3, 0.3):
            assert drive(stiff, KNEE, target, 50)[-1][0] == pytest.approx(target, abs=1e-3)
            assert drive(loose, KNEE, target, 50)[-1][0] == pytest.approx(target - 0.05, abs=1e-3)
    finally:
        stiff.close()
        loose.close()


def test_backlash_leaves_an_unloaded_joint_free_inside_the_play():
    """A hip swings the leg in the horizontal plane (no load, no friction in the joint): swung back to the
    target, the leg goes on coasting inside the play, with no torque, and never leaves it."""
    world = hung(SimConfig(backlash_rad=0.1))
    try:
        drive(world, HIP, 0.4, 60)
        trace = drive(world, HIP, 0.0, 200)
    finally:
        world.close()
    settled = trace[100:]
    assert all(abs(p) <= 0.05 + 0.005 for p, _, _ in settled)
    coasting = [v for _, v, t in settled if abs(t) < 1e-9]
    assert len(coasting) > 50 and max(abs(v) for v in coasting) > 0.01  # moving, untouched by the motor


def test_torque_follows_the_torque_speed_line():
    """Each physics step the torque is at most stall * (1 - speed / no-load speed) at the speed the step began
    with (the spec's torque and speed); a hip asked to swing at full speed gets exactly that much."""
    world = hung(SimConfig(torque_speed_line=True))
    try:
        trace = drive(world, HIP, 0.8, 20)
    finally:
        world.close()
    speeds = [0.0] + [v for _, v, _ in trace]
    for (_, _, torque), start in zip(trace, speeds):
        line = HINGE.torque * (1 - start / HINGE.speed)
        assert torque <= line + 1e-6
    accelerating = [(t, s) for (_, _, t), s in zip(trace, speeds) if s < 0.9 * HINGE.speed][:6]
    assert len(accelerating) == 6
    for torque, start in accelerating:
        assert torque == pytest.approx(HINGE.torque * (1 - start / HINGE.speed), rel=1e-3)
    assert max(t * s for t, s in accelerating) <= HINGE.torque * HINGE.speed / 4 * (1 + 1e-6)  # 1.5 W at most


def test_the_ideal_motor_has_full_torque_at_speed():
    """The model the line replaces: full torque at any speed (so the line test above is not vacuous)."""
    world = hung(SimConfig())
    try:
        trace = drive(world, HIP, 0.8, 20)
    finally:
        world.close()
    assert [t for _, _, t in trace[:4]] == pytest.approx([HINGE.torque] * 4, rel=1e-3)
    assert trace[3][1] > 0.3 * HINGE.speed


@pytest.mark.parametrize(
    "config, message",
    [
        (SimConfig(latency_s=0.003), "whole number of physics steps"),
        (SimConfig(latency_s=-0.005), "whole number of physics steps"),
        (SimConfig(deadband_rad=-0.01), "must not be negative"),
        (SimConfig(backlash_rad=-0.01), "must not be negative"),
    ],
)
def test_bad_servo_settings_are_refused(config, message):
    with pytest.raises(SettingsError, match=message):
        World(GEOMETRY, config, 0.02)


def test_sim_eval_takes_the_servo_model_options_and_checks_them():
    from click.testing import CliRunner

    from robotctl.host.cli import cli

    example = str(Path(__file__).resolve().parent.parent / "examples" / "spider9-forward.json")

    def fitness(*options: str) -> float:
        result = CliRunner().invoke(cli, ["sim", "eval", "spider9", example, "--duration", "3", "--json", *options])
        assert result.exit_code == 0, result.output
        return json.loads(result.stdout)["fitness"]

    ideal = fitness()
    assert fitness("--backlash", "1") != ideal and fitness("--torque-speed-line") != ideal
    refused = CliRunner().invoke(cli, ["sim", "eval", "spider9", example, "--duration", "1", "--latency", "0.003"])
    assert refused.exit_code == 1 and "not a whole number of physics steps" in refused.output
    assert CliRunner().invoke(cli, ["sim", "eval", "spider9", example, "--deadband", "-1"]).exit_code == 2
