"""The PyBullet simulator: determinism, servo limits, axis conventions, failure detection."""

import math

import numpy as np
import pytest
from support import random_controller

from robotctl.core.body import load_body
from robotctl.core.controller import Controller, ControllerError
from robotctl.core.errors import SimulationError
from robotctl.core.geometry import build_geometry
from robotctl.core.modules import load_module_set
from robotctl.core.topology import topology
from robotctl.sim.simulator import SimConfig, evaluate
from robotctl.sim.world import World, pybullet


@pytest.fixture(scope="module")
def spider9():
    return load_body("spider9")


def test_same_inputs_give_the_same_trajectory(spider9):
    controller = random_controller("spider9", 2, 0.0)
    a = evaluate(spider9, controller, duration=5.0)
    b = evaluate(spider9, controller, duration=5.0)
    assert np.array_equal(a.trajectory.x, b.trajectory.x)
    assert np.array_equal(a.trajectory.yaw, b.trajectory.yaw)
    assert a.score.fitness == b.score.fitness
    assert a.score.displacement_m > 0.01  # it moved, so the comparison means something


def test_trajectory_is_sampled_every_tick_and_scored_from_the_start_heading(spider9):
    result = evaluate(spider9, random_controller("spider9", 2, 0.0), duration=2.0)
    traj = result.trajectory
    assert len(traj) == 2 * 50 + 1
    assert traj.t[0] == 0.0 and traj.t[-1] == pytest.approx(2.0)
    assert abs(traj.x[0]) < 0.05 and abs(traj.y[0]) < 0.05  # placed at the origin, facing +x, then settled
    assert result.score.heading_deg == pytest.approx(math.degrees(traj.yaw[0]))


def test_robot_is_placed_facing_plus_x_with_the_core_on_the_floor(spider9):
    world = World(build_geometry(spider9, load_module_set()), SimConfig(), 0.02)
    try:
        for _ in range(25):
            world.set_targets(np.zeros(len(world.joints)))
            world.advance()
        x, y, z, heading = world.core_pose()
        assert abs(heading) < math.radians(0.5)  # forward axis (core +y) along world +x
        assert z == pytest.approx(0.0603 / 2, abs=0.003)  # the V1 core's half height
        assert world.lowest_point() == pytest.approx(0.0, abs=0.003)
    finally:
        world.close()


def test_zero_weights_stay_put(spider9):
    topo = topology(spider9)
    still = Controller(topo, np.zeros(topo.n_weights), 0.0, math.radians(60))
    result = evaluate(spider9, still, duration=20.0)
    assert result.score.displacement_m < 0.01  # a walking spider9 covers about 2 m in 60 s
    assert abs(result.score.fitness) < 1e-3


def test_noise_is_seeded(spider9):
    controller = random_controller("spider9", 2, 0.0)
    noisy = SimConfig(target_noise_rad=0.05)
    a = evaluate(spider9, controller, duration=3.0, seed=1, config=noisy)
    b = evaluate(spider9, controller, duration=3.0, seed=1, config=noisy)
    c = evaluate(spider9, controller, duration=3.0, seed=2, config=noisy)
    assert np.array_equal(a.trajectory.x, b.trajectory.x)
    assert not np.array_equal(a.trajectory.x, c.trajectory.x)


@pytest.mark.parametrize("modules", ["v1", "revolve2019"])
def test_built_robot_has_the_spec_mass(modules):
    body = load_body("gecko7")
    spec = load_module_set(modules)
    world = World(build_geometry(body, spec), SimConfig(modules=modules), 0.02)
    try:
        c = world.client
        built = sum(c.getDynamicsInfo(world.robot, link)[0] for link in range(-1, c.getNumJoints(world.robot)))
    finally:
        world.close()
    expected = spec.core.mass + len(body.bricks) * spec.brick.mass + len(body.hinges) * spec.hinge.mass
    assert built == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("modules", ["v1", "revolve2019"])
def test_servo_torque_and_speed_limits_hold(spider9, modules):
    spec = load_module_set(modules).hinge
    peak = {"speed": 0.0, "torque": 0.0}

    def watch(world, t):
        _, velocity, torque = world.joint_states()
        peak["speed"] = max(peak["speed"], float(np.max(np.abs(velocity))))
        peak["torque"] = max(peak["torque"], float(np.max(np.abs(torque))))

    evaluate(
        spider9,
        random_controller("spider9", 3, 0.0, modules),
        duration=5.0,
        config=SimConfig(modules=modules),
        observer=watch,
    )
    assert peak["torque"] <= spec.torque * (1 + 1e-6)
    assert peak["speed"] <= spec.speed * 1.05
    assert peak["speed"] > 0.1  # the joints did move


def _link_position(world: World, hinge_index: int) -> np.ndarray:
    return np.array(world.client.getLinkState(world.robot, world.joints[hinge_index])[0])


def test_yaw_hinges_swing_and_pitch_hinges_lift(spider9):
    """Drive one hip (yaw) and one knee (pitch) of a robot held in the air and watch the limbs move."""
    geometry = build_geometry(spider9, load_module_set())
    world = World(geometry, SimConfig(), 0.02)
    try:
        c = world.client
        c.createConstraint(
            world.robot, -1, -1, -1, pybullet.JOINT_FIXED, [0, 0, 0], [0, 0, 0], [0, 0, 0.3]
        )  # hang the core
        kinds = geometry.joint_kinds()
        hip = next(i for i, j in enumerate(geometry.joints) if kinds[j.hinge_id] == "yaw")
        knee = next(i for i, j in enumerate(geometry.joints) if kinds[j.hinge_id] == "pitch")
        targets = np.zeros(len(world.joints))
        for _ in range(50):
            world.set_targets(targets)
            world.advance()
        before = {i: _link_position(world, i) for i in range(len(world.joints))}
        targets[knee] = 0.5
        for _ in range(50):
            world.set_targets(targets)
            world.advance()
        positions, _, _ = world.joint_states()
        assert positions[knee] == pytest.approx(0.5, abs=0.02)
        # the knee's own link carries the foot brick: a positive pitch raises it
        lifted = _link_position(world, knee)
        assert lifted[2] > before[knee][2] + 0.005
        targets[knee] = 0.0
        targets[hip] = 0.5
        for _ in range(50):
            world.set_targets(targets)
            world.advance()
        swung = _link_position(world, hip + 1)  # the knee link rides on the hip
        moved = swung - before[hip + 1]
        assert np.hypot(moved[0], moved[1]) > 0.01  # swings in the horizontal plane
        assert abs(moved[2]) < 0.005
    finally:
        world.close()


def test_physics_step_must_divide_the_control_period(spider9):
    with pytest.raises(ValueError, match="does not divide"):
        World(build_geometry(spider9, load_module_set()), SimConfig(physics_hz=130.0), 0.02)


def test_a_robot_that_flies_off_is_an_error(spider9):
    def launch(world, t):
        if t >= 0.5:
            world.client.resetBasePositionAndOrientation(world.robot, [0, 0, 2.0], [0, 0, 0, 1])

    with pytest.raises(SimulationError, match="above the floor"):
        evaluate(spider9, random_controller("spider9", 2, 0.0), duration=2.0, observer=launch)


def test_a_robot_through_the_floor_is_an_error(spider9):
    def sink(world, t):
        if t >= 0.5:
            world.client.resetBasePositionAndOrientation(world.robot, [0, 0, -0.3], [0, 0, 0, 1])

    with pytest.raises(SimulationError, match="below the floor"):
        evaluate(spider9, random_controller("spider9", 2, 0.0), duration=2.0, observer=sink)


def test_controller_for_another_body_is_refused(spider9):
    with pytest.raises(ControllerError, match="gecko7"):
        evaluate(spider9, random_controller("gecko7", 1, 0.0), duration=1.0)


def test_amplitude_beyond_the_joint_range_is_refused(spider9):
    wide = random_controller("spider9", 1, 0.0)  # 60 degrees: the paper-era modules only reach 45
    with pytest.raises(ValueError, match="exceeds the joint range"):
        evaluate(spider9, wide, duration=1.0, config=SimConfig(modules="revolve2019"))


def test_direction_override_rescores_the_same_run(spider9):
    controller = random_controller("spider9", 2, 40.0)
    own = evaluate(spider9, controller, duration=3.0)
    other = evaluate(spider9, controller, direction=-40.0, duration=3.0)
    assert own.score.direction_deg == 40.0 and other.score.direction_deg == -40.0
    assert np.array_equal(own.trajectory.x, other.trajectory.x)
    assert own.score.fitness != other.score.fitness
