"""The PyBullet simulator: build a body, run a controller on it, return the trajectory and its score.

The controller runs in the same runtime as on the robot (`core.runtime`), on simulated time. Its joint
output (`SimJoints`) gives PyBullet, as position targets, the angles the robot's pulse map (`core.pulses`:
calibration, direction and clamps; uncalibrated default servos unless a map is given) turns the servos to.

Servo model: each tick of the controller (its own rate, 50 Hz by default) sets position targets that are held
until the next tick (the zero-order hold the robot has); PyBullet's position motors reach them within the
module set's torque and speed limits. The physics step divides the control period exactly. A more realistic
servo (torque-speed line, deadband, backlash, latency; each a `SimConfig` setting, off by default) runs
between the commands and those motors (`servo_model.ServoModel`).

Timeline of an evaluation: the robot is placed at rest just above the ground with its joints at zero, the
runtime ramps its joints to the CPG's first targets, the robot settles, and only then does the trial start
(t = 0, the start pose): settling is not counted, as on the robot.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import partial

import numpy as np
from scipy.spatial.transform import Rotation

from ..core.body import Body
from ..core.controller import Controller
from ..core.errors import ControllerError, SettingsError, SimulationError
from ..core.fitness import Score, score
from ..core.geometry import Geometry, build_geometry
from ..core.modules import load_module_set
from ..core.pulses import PulseMap, ServoCalibration
from ..core.runtime import RAMP_SPEED_RAD_S, REST_S, ControllerRuntime
from ..core.topology import topology
from ..core.trajectory import Trajectory
from .as_built import AsBuilt, TrueServos, vary
from .servo_model import NO_TORQUE, ServoModel
from .urdf import to_urdf


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """PyBullet's C code prints banners to file descriptors 1 and 2; keep them off stdout (it may carry
    --json) and stderr (progress and messages)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 1)
            os.dup2(devnull.fileno(), 2)
            yield
    finally:
        for fd, copy in zip((1, 2), saved):
            os.dup2(copy, fd)
            os.close(copy)


with _quiet():
    import pybullet
    import pybullet_data


# Bullet's own linear and angular damping of a multibody (0.04 per second, in single precision, as Bullet stores
# it: this value gives the same trajectories to the bit), set here so that it is a choice, not a default: it
# drains a little of every link's velocity each step (at 0, spider9's shipped gait scores 1.4 % less over 20 s,
# spider17's moves by 18 %). docs/simulator.md lists every physics setting.
LINK_DAMPING = float(np.float32(0.04))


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

    def to_dict(self) -> dict:
        data = self.score.to_dict()
        data["trajectory"] = [
            [float(t), float(x), float(y), float(h)]
            for t, x, y, h in zip(self.trajectory.t, self.trajectory.x, self.trajectory.y, self.trajectory.yaw)
        ]
        return data


def open_arena(config: SimConfig, friction: float) -> int:
    """A PyBullet physics server with gravity, the physics settings of `config` and a flat floor of the module
    set's `friction` (the square root of it, see `World`): its client id."""
    with _quiet():
        cid = pybullet.connect(pybullet.GUI if config.gui else pybullet.DIRECT)
    c = _Client(cid)
    c.setAdditionalSearchPath(pybullet_data.getDataPath())
    c.setGravity(0, 0, -9.81)
    c.setPhysicsEngineParameter(
        fixedTimeStep=1.0 / config.physics_hz,
        numSolverIterations=config.solver_iterations,
        deterministicOverlappingPairs=1,
    )
    c.changeDynamics(c.loadURDF("plane.urdf"), -1, lateralFriction=math.sqrt(friction))
    return cid


class World:
    """One robot on a flat floor: in a PyBullet world of its own, or (`cid`, `origin`) placed in an arena that
    `open_arena` made and that holds other robots too (the virtual lab's)."""

    FORWARD_YAW = -math.pi / 2  # core yaw that points the robot's forward axis (core +y) along world +x

    def __init__(
        self,
        geometry: Geometry,
        config: SimConfig,
        control_dt: float,
        cid: int | None = None,
        origin: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        substeps = config.physics_hz * control_dt
        if abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
            raise SettingsError(
                f"physics rate {config.physics_hz} Hz does not divide the control period {control_dt} s"
            )
        self.geometry, self.config, self.origin = geometry, config, origin
        self.substeps = int(round(substeps))
        self.owns_arena = cid is None
        self.cid = open_arena(config, geometry.modules.friction) if cid is None else cid
        c = _Client(self.cid)
        self.client = c
        # Bullet's contact friction is the product of the two bodies' (btManifoldResult's
        # calculateCombinedFriction): the square root on floor and links makes every contact, robot-floor and
        # robot-robot, have the spec's coefficient.
        friction = math.sqrt(geometry.modules.friction)
        self.robot = self._load_robot()
        for link in range(-1, c.getNumJoints(self.robot)):
            c.changeDynamics(self.robot, link, lateralFriction=friction)
        for link in range(-1, c.getNumJoints(self.robot)):  # a call of its own: given beside lateralFriction, PyBullet
            c.changeDynamics(
                self.robot, link, linearDamping=LINK_DAMPING, angularDamping=LINK_DAMPING
            )  # 3.2.7 moves the gait
        names = {c.getJointInfo(self.robot, j)[1].decode(): j for j in range(c.getNumJoints(self.robot))}
        self.joints = [names[j.hinge_id] for j in geometry.joints]  # PyBullet index of each hinge, hinge order
        # The base's pose is reported at its centre of mass; the core sits at its link frame.
        dynamics = c.getDynamicsInfo(self.robot, -1)
        self._com_to_core = c.invertTransform(dynamics[3], dynamics[4])
        # Box corners per link (geometry order: base, then one link per hinge), in the link frame.
        self._corners = [
            np.vstack(
                [
                    b.position + b.rotation @ (np.array(signs) * b.size / 2)
                    for b in link.boxes
                    for signs in _CORNER_SIGNS
                ]
            )
            for link in geometry.links
        ]
        self.torque = [j.torque for j in geometry.joints]
        self.speed = [j.speed for j in geometry.joints]
        # PyBullet's motor asks for joint speed positionGain * error / step: scale the gain with the step so
        # that the servo's response (its bandwidth) does not change with the physics step.
        self._gains = [config.servo_bandwidth / config.physics_hz] * len(self.joints)
        self._ones = [1.0] * len(self.joints)
        self._limit_speeds()
        self._check_mass()
        self.servos = ServoModel(self) if ServoModel.wanted(config) else None

    def _spawn_pose(self) -> tuple[list[float], tuple]:
        """Where the robot is placed: just above the floor at its origin, facing +x, joints at zero."""
        return [*self.origin, -self.geometry.lowest_point + 0.002], self.client.getQuaternionFromEuler(
            [0, 0, self.FORWARD_YAW]
        )

    def _load_robot(self) -> int:
        with tempfile.TemporaryDirectory() as folder:
            path = os.path.join(folder, "robot.urdf")
            with open(path, "w") as f:
                f.write(to_urdf(self.geometry))
            flags = (
                pybullet.URDF_USE_INERTIA_FROM_FILE
                | pybullet.URDF_USE_SELF_COLLISION
                | pybullet.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT
            )
            return self.client.loadURDF(path, *self._spawn_pose(), flags=flags)

    def put_back(self) -> None:
        """The robot placed again as it was spawned, at rest, its joints at zero (a person carrying it back
        to its start); its servos keep their state (relaxed ones stay limp)."""
        c = self.client
        c.resetBasePositionAndOrientation(self.robot, *self._spawn_pose())
        c.resetBaseVelocity(self.robot, [0, 0, 0], [0, 0, 0])
        for joint in self.joints:
            c.resetJointState(self.robot, joint, 0.0, 0.0)

    def _check_mass(self) -> None:
        c = self.client
        built = sum(c.getDynamicsInfo(self.robot, link)[0] for link in range(-1, c.getNumJoints(self.robot)))
        if abs(built - self.geometry.mass) > 1e-6 * max(1.0, self.geometry.mass):
            raise SimulationError(
                f"built robot weighs {built:.6f} kg, the module spec says {self.geometry.mass:.6f} kg"
            )

    def _limit_speeds(self) -> None:
        """Set each motor's speed limit once: PyBullet keeps it, and the per-tick array call cannot set it."""
        for joint, speed in zip(self.joints, self.speed):
            pybullet.setJointMotorControl2(
                self.robot,
                joint,
                pybullet.POSITION_CONTROL,
                targetPosition=0.0,
                force=0.0,
                maxVelocity=float(speed),
                physicsClientId=self.cid,
            )

    # set_targets, advance and base_pose run every tick: they call pybullet directly, without keywords to merge.
    def set_targets(self, targets: np.ndarray) -> None:
        """Command the servos (through the servo model when one is set)."""
        if self.servos is not None:
            self.servos.command(targets)
        else:
            self._drive(targets, self.torque)

    def _drive(self, targets, forces) -> None:
        """PyBullet's position motors: these targets, at most these torques."""
        pybullet.setJointMotorControlArray(
            self.robot,
            self.joints,
            pybullet.POSITION_CONTROL,
            targetPositions=targets,
            forces=forces,
            positionGains=self._gains,
            velocityGains=self._ones,
            physicsClientId=self.cid,
        )

    def advance(self) -> None:
        """One control period of physics."""
        step, cid, servos = pybullet.stepSimulation, self.cid, self.servos
        for _ in range(self.substeps):
            if servos is not None:
                servos.update()
            step(physicsClientId=cid)

    def before_step(self) -> None:
        """What `advance` does before each physics step, for an arena that steps the world itself (the lab's)."""
        if self.servos is not None:
            self.servos.update()

    def base_pose(self) -> tuple[tuple, tuple]:
        """The base link's reported pose (centre of mass position, quaternion): cheap, for every tick."""
        return pybullet.getBasePositionAndOrientation(self.robot, physicsClientId=self.cid)

    def _core_frames(self, base_poses: np.ndarray):
        """Core frame positions and rotations for base poses (rows: position xyz, quaternion xyzw)."""
        rotation = Rotation.from_quat(base_poses[:, 3:7])
        offset, turn = self._com_to_core
        return base_poses[:, :3] + rotation.apply(offset), rotation * Rotation.from_quat(turn)

    def core_poses(self, base_poses: np.ndarray) -> np.ndarray:
        """Core x, y, z and heading for an array of base poses (see `_core_frames`)."""
        position, rotation = self._core_frames(base_poses)
        forward = rotation.apply([0.0, 1.0, 0.0])  # the core's +y
        return np.column_stack([position, np.arctan2(forward[:, 1], forward[:, 0])])

    def core_pose(self) -> tuple[float, float, float, float]:
        """Core centre x, y, z and heading (direction of the forward axis, counter-clockwise from +x)."""
        position, orientation = self.base_pose()
        return tuple(float(v) for v in self.core_poses(np.array([[*position, *orientation]]))[0])

    def _frames(self) -> list[tuple]:
        """World pose (position, quaternion) of the core frame, then of each hinge's link (geometry order)."""
        c = self.client
        frames = [c.multiplyTransforms(*self.base_pose(), *self._com_to_core)]
        frames += [(state[4], state[5]) for state in c.getLinkStates(self.robot, self.joints)]
        return frames

    def boxes(self) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
        """Every geometry box of the robot as it is now: (module id, size, centre, rotation: the box's axes as
        columns), in the world frame; posed by PyBullet's link states (for the virtual lab's camera)."""
        placed = []
        for (position, orientation), link in zip(self._frames(), self.geometry.links):
            turn = np.array(self.client.getMatrixFromQuaternion(orientation)).reshape(3, 3)
            placed += [
                (b.module_id, b.size, np.asarray(position) + turn @ b.position, turn @ b.rotation) for b in link.boxes
            ]
        return placed

    def lowest_point(self, frames: list[tuple] | None = None) -> float:
        """Height of the lowest box corner of the whole robot."""
        lowest = math.inf
        for (position, orientation), corners in zip(frames or self._frames(), self._corners):
            z_row = np.array(self.client.getMatrixFromQuaternion(orientation)[6:9])  # world z of each link axis
            lowest = min(lowest, float(np.min(corners @ z_row)) + position[2])
        return lowest

    def joint_states(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions, velocities and applied motor torques of the hinges, in hinge order."""
        states = self.client.getJointStates(self.robot, self.joints)
        return tuple(np.array([s[k] for s in states]) for k in (0, 1, 3))

    def check(self, t: float) -> None:
        """The safety checks of every tenth tick, from PyBullet's own transforms (cheap: no scipy per call)."""
        frames = self._frames()
        (x, y, z), orientation = frames[0]
        if not all(math.isfinite(v) for v in (x, y, z, *orientation)):
            raise SimulationError(f"physics produced a non-finite core pose at t = {t:.3f} s")
        if z > self.config.max_core_height:
            raise SimulationError(
                f"the core is {z:.3f} m above the floor at t = {t:.3f} s (limit {self.config.max_core_height} m)"
            )
        low = self.lowest_point(frames)
        if low < -self.config.floor_tolerance:
            raise SimulationError(f"part of the robot is {-low:.3f} m below the floor at t = {t:.3f} s")

    def relax(self) -> None:
        """The motors give no torque: the joints go limp (an unpowered servo), until the next command."""
        if self.servos is not None:
            self.servos.relax()
        self._drive(self.joint_states()[0], [NO_TORQUE] * len(self.joints))

    def close(self) -> None:
        """Disconnect the world's own physics server (an arena's is its maker's to close)."""
        if self.owns_arena:
            self.client.disconnect()


_CORNER_SIGNS = [(sx, sy, sz) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]


class _Client:
    """The pybullet module bound to one physics server (cheaper per call than pybullet_utils' BulletClient)."""

    def __init__(self, cid: int) -> None:
        self.cid = cid

    def __getattr__(self, name: str):
        bound = partial(getattr(pybullet, name), physicsClientId=self.cid)
        setattr(self, name, bound)  # resolve each function once
        return bound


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
) -> Evaluation:
    """Run `controller` on `body` for `duration` seconds and score it for `direction` (degrees; default:
    the controller's own). Deterministic: the same inputs and seed give the same trajectory.

    `observer(world, t)` is called at every control tick (for video or inspection). `pulse_map` is the
    robot's (its robotd.toml mappings and calibration); by default, uncalibrated servos of `as_built`'s
    mappings, or default ones. `as_built`: a robot as built (`sim.as_built`) instead of the nominal one: its
    gap's servo model, its servos' true neutrals and directions, its friction and link masses.
    """
    controller.check_body(topology(body))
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
        runtime = ControllerRuntime(controller.cpg(), output, config.ramp_speed_rad_s)
        runtime.reset()
        _settle(world, runtime, dt)
        output.noise_rad = config.target_noise_rad
        poses = np.empty((ticks + 1, 7))
        for k in range(ticks + 1):
            t = k * dt
            position, orientation = world.base_pose()
            poses[k, :3], poses[k, 3:] = position, orientation
            if k % 10 == 0 or k == ticks:
                world.check(t)
            if observer is not None:
                observer(world, t)
            if k == ticks:
                break
            if k == 0:
                runtime.start()
            else:
                runtime.tick(dt)
            world.advance()
        core = world.core_poses(poses)
    finally:
        world.close()
    trajectory = Trajectory(np.arange(ticks + 1) * dt, core[:, 0], core[:, 1], np.unwrap(core[:, 3]))
    return Evaluation(trajectory, score(trajectory, direction), config)


def _settle(world: World, runtime: ControllerRuntime, dt: float) -> None:
    """The runtime's ramp from neutral to the first targets, one step per control period, then rest: the
    pre-trial period."""
    while not runtime.ramp_in(dt):
        world.advance()
    for _ in range(int(round(world.config.rest_s / dt))):
        world.advance()
    world.check(-dt)
