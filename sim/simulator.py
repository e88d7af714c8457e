"""The PyBullet simulator: build a body, run a controller on it, return the trajectory and its score.

The controller runs in the same runtime as on the robot (`core.runtime`), on simulated time. Its joint
output (`SimJoints`) gives PyBullet, as position targets, the angles the robot's pulse map (`core.pulses`:
calibration, direction and clamps; uncalibrated default servos unless a map is given) turns the servos to.

Servo model: each tick of the controller (its own rate, 50 Hz by default) sets position targets that are held
until the next tick (the zero-order hold the robot has); PyBullet's position motors reach them within the
module set's torque and speed limits. The physics step divides the control period exactly. A more realistic
servo (torque-speed line, deadband, backlash, latency; each a `SimConfig` setting, off by default) runs
between the commands and those motors (`servo_model.ServoModel`).

Timeline of an evaluation (in a `world.World` of its own): the robot is placed at rest just above the ground
with its joints at zero, the runtime ramps its joints to the CPG's first targets, the robot settles, and only
then does the trial start (t = 0, the start pose): settling is not counted, as on the robot.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..core.body import Body
from ..core.controller import Controller
from ..core.errors import ControllerError
from ..core.fitness import Score, score
from ..core.geometry import build_geometry
from ..core.modules import load_module_set
from ..core.pulses import PulseMap, ServoCalibration
from ..core.runtime import RAMP_SPEED_RAD_S, REST_S, ControllerRuntime
from ..core.topology import topology
from ..core.trajectory import Trajectory
from .as_built import AsBuilt, TrueServos, vary
from .closed_loop import ClosedLoop, Held, LoopRun
from .world import World


@dataclass(frozen=True)
class SimConfig:
    physics_hz: float = 200.0  # physics steps per second; must be a whole multiple of the control rate
    solver_iterations: int = 20  # fewer let a robot holding a static pose creep (10: 12 mm in 20 s, 20: 4 mm)
    servo_bandwidth: float = 30.0  # 1/s: servo speed = bandwidth * position error, up to the speed limit
    modules: str | None = None  # module set name; None = the default (physical V1)
    ramp_speed_rad_s: float = RAMP_SPEED_RAD_S  # joint speed of the runtime's ramp to the first targets
    rest_s: float = REST_S  # rest after the ramp, before t = 0 (robotd's too)
    target_noise_rad: float = (
        0.0  # Gaussian noise on every trial tick's joint targets (seeded), clipped by the pulse map
    )
    # The servo model beyond the ideal position motor (`servo_model.ServoModel`); each part is off by default.
    torque_speed_line: bool = (
        False  # torque available falls from the spec's (stall) at rest to 0 at its speed (no load)
    )
    deadband_rad: float = 0.0  # a command closer than this to the servo's held target is ignored
    backlash_rad: float = 0.0  # play between motor and output (its whole width)
    latency_s: float = 0.0  # commands reach the servos this much later; a whole number of physics steps
    max_core_height: float = 0.5
    floor_tolerance: float = 0.02  # a box corner more than this below the floor has fallen through it
    gui: bool = False


@dataclass
class Evaluation:
    trajectory: Trajectory  # the core at every control tick, from t = 0 to the end
    score: Score
    config: SimConfig
    steering: np.ndarray | None = None  # with a closed loop: the signal applied at every control tick
    stopped: bool = False  # ended early by its `Stop`: trajectory and score cover the first `Stop.at_s` only

    def to_dict(self) -> dict:
        data = self.score.to_dict()
        data["trajectory"] = [
            [float(t), float(x), float(y), float(h)]
            for t, x, y, h in zip(self.trajectory.t, self.trajectory.x, self.trajectory.y, self.trajectory.yaw)
        ]
        return data


class SimJoints:
    """The runtime's joint output in the simulator: commanded angles -> the angles the robot's pulses turn
    its servos to -> PyBullet targets: servos that match the calibration, or `servos` (a robot as built: its
    pulses turn its true servos). Noise, when set, is added to the commanded angles before the pulse map, so it
    is clipped as the robot would clip it."""

    def __init__(
        self, world: World, pulse_map: PulseMap, rng: np.random.Generator, servos: TrueServos | None = None
    ) -> None:
        if pulse_map.count != len(world.joints):
            raise ValueError(f"{pulse_map.count} pulse mappings for {len(world.joints)} joints")
        self.world, self.pulse_map, self.rng, self.count, self.servos = world, pulse_map, rng, pulse_map.count, servos
        self.noise_rad = 0.0
        self.targets = np.zeros(self.count)  # the last PyBullet targets (a buffer the next command overwrites)

    def command(self, angles: np.ndarray) -> None:
        if self.noise_rad > 0:
            angles = angles + self.rng.normal(0.0, self.noise_rad, angles.shape)
        self.targets = (
            self.pulse_map.told(angles) if self.servos is None else self.servos.angles(self.pulse_map.pulses(angles))
        )
        self.world.set_targets(self.targets)


Observer = Callable[[World, float], None]


@dataclass(frozen=True)
class Stop:
    """Stop a trial at `at_s` if `when` says so of its trajectory so far: a learner's early stop
    (`sim.learning.early_stop`), which saves the rest of a trial that cannot win."""

    at_s: float
    when: Callable[[Trajectory], bool]


def evaluate(
    body: Body,
    controller: Controller,
    direction: float | None = None,
    duration: float = 60.0,
    seed: int = 0,
    config: SimConfig = SimConfig(),
    observer: Observer | None = None,
    pulse_map: PulseMap | None = None,
    as_built: AsBuilt | None = None,
    loop: ClosedLoop | Held | None = None,
    stop: Stop | None = None,
) -> Evaluation:
    """Run `controller` on `body` for `duration` seconds and score it for `direction` (degrees; default:
    the controller's own). Deterministic: the same inputs and seed give the same trajectory.

    `observer(world, t)` is called at every control tick (for video or inspection). `pulse_map` is the
    robot's (its robotd.toml mappings and calibration); by default, uncalibrated servos of `as_built`'s
    mappings, or default ones. `as_built`: a robot as built (`sim.as_built`) instead of the nominal one: its
    gap's servo model, its servos' true neutrals and directions, its friction and link masses. `loop`: steer
    toward `direction` from the start pose with the controller's steering gains (`closed_loop`), or hold a signal
    (`closed_loop.Held`). `stop`: end the trial early if its rule says so (`Evaluation.stopped`).
    """
    controller.check_body(topology(body))
    if loop is not None and controller.steering is None:
        raise ControllerError(
            f"{controller.body_name} controller: a closed loop needs steering gains and its file has none; learn "
            "them with `robotctl steering learn`"
        )
    geometry = build_geometry(body, load_module_set(config.modules))
    limit = geometry.joints[0].upper
    if controller.amplitude_rad > limit + 1e-9:
        raise ControllerError(
            f"controller amplitude {math.degrees(controller.amplitude_rad):.1f} deg exceeds the joint range "
            f"+-{math.degrees(limit):.1f} deg of the {geometry.modules.name} modules"
        )
    direction = controller.direction_deg if direction is None else float(direction)
    dt = 1.0 / controller.rate_hz
    ticks = int(round(duration * controller.rate_hz))
    rng = np.random.default_rng(seed)
    servos = None
    if as_built is not None:
        config = as_built.gap.servo_config(config, as_built.mappings[0].degrees_per_us)
        pulse_map = pulse_map or PulseMap(as_built.mappings, [ServoCalibration()] * len(as_built.mappings), limit)
        servos = TrueServos(as_built.truth, as_built.mappings, limit)
    world = World(geometry, config, dt)
    try:
        if as_built is not None:
            vary(world, as_built.truth)
        output = SimJoints(world, pulse_map or PulseMap.uncalibrated(len(world.joints), limit), rng, servos)
        runtime = ControllerRuntime(controller.cpg(), output, config.ramp_speed_rad_s, controller.steering)
        runtime.reset()
        _settle(world, runtime, dt)
        output.noise_rad = config.target_noise_rad
        steering = None if loop is None else np.zeros(ticks + 1)
        run = None
        if loop is not None:
            x, y, _, heading = world.core_pose()
            run = loop.run((x, y), heading + math.radians(direction), seed)
        check = None if stop is None else (int(round(stop.at_s * controller.rate_hz)), stop.when)
        core = world.core_poses(_trial(world, runtime, ticks, dt, observer, run, steering, check))
    finally:
        world.close()
    trajectory = _trajectory(core, dt)
    stopped = len(core) < ticks + 1
    if stopped and steering is not None:
        steering = steering[: len(core)]
    return Evaluation(trajectory, score(trajectory, direction), config, steering, stopped)


def _trajectory(core: np.ndarray, dt: float) -> Trajectory:
    """The core's trajectory from its poses at every control tick (rows: x, y, z, heading)."""
    return Trajectory(np.arange(len(core)) * dt, core[:, 0], core[:, 1], np.unwrap(core[:, 3]))


def _trial(
    world: World,
    runtime: ControllerRuntime,
    ticks: int,
    dt: float,
    observer: Observer | None,
    loop: LoopRun | Held | None = None,
    steering: np.ndarray | None = None,
    check: tuple[int, Callable[[Trajectory], bool]] | None = None,
) -> np.ndarray:
    """The trial from t = 0 (the start pose) to `ticks` control periods: the base pose at every tick (rows:
    position xyz, quaternion xyzw), the safety checks every tenth tick and at the end, the observer at each;
    with a loop, the signal it asks for before each tick, and the one applied (`steering`) at each. With
    `check` (a tick, a rule): at that tick the rule may end the trial, which then returns the poses so far."""
    poses = np.empty((ticks + 1, 7))
    for k in range(ticks + 1):
        t = k * dt
        position, orientation = world.base_pose()
        poses[k, :3], poses[k, 3:] = position, orientation
        if k % 10 == 0 or k == ticks:
            world.check(t)
        if observer is not None:
            observer(world, t)
        if loop is not None and steering is not None and runtime.steering is not None:
            x, y, _, _ = world.core_pose()
            runtime.steer(loop.update(t, x, y))
            steering[k] = runtime.steering.applied
        if k == ticks:
            break
        if check is not None and k == check[0] and 0 < k:
            if k % 10:
                world.check(t)  # the end of a trial is checked
            if check[1](_trajectory(world.core_poses(poses[: k + 1]), dt)):
                return poses[: k + 1]
        if k == 0:
            runtime.start()
        else:
            runtime.tick(dt)
        world.advance()
    return poses


def _settle(world: World, runtime: ControllerRuntime, dt: float) -> None:
    """The runtime's ramp from neutral to the first targets, one step per control period, then rest: the
    pre-trial period."""
    while not runtime.ramp_in(dt):
        world.advance()
    for _ in range(int(round(world.config.rest_s / dt))):
        world.advance()
    world.check(-dt)
