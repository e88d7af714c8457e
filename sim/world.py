"""One robot on a flat floor in PyBullet (`World`): built from its geometry, its motors driven, its pose, boxes
and joint states read back. A world opens a physics server of its own (an evaluation's), or is placed in an
`Arena` that holds other robots too and that its maker steps (the virtual lab's).

pybullet is imported here, quietly: every part of robotctl that calls it takes it from this module.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import tempfile
from collections.abc import Iterator
from functools import partial
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial.transform import Rotation

from ..core.errors import SettingsError, SimulationError
from ..core.geometry import Geometry
from .servo_model import NO_TORQUE, ServoModel
from .urdf import to_urdf

if TYPE_CHECKING:
    from .simulator import SimConfig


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


class Arena:
    """A PyBullet physics server with gravity, the physics settings of `config` and a flat floor of the module
    set's `friction` (the square root of it, see `World`): one world's own, or shared by the lab's robots."""

    def __init__(self, config: SimConfig, friction: float) -> None:
        with _quiet():
            self.cid = pybullet.connect(pybullet.GUI if config.gui else pybullet.DIRECT)
        c = _Client(self.cid)
        c.setAdditionalSearchPath(pybullet_data.getDataPath())
        c.setGravity(0, 0, -9.81)
        c.setPhysicsEngineParameter(
            fixedTimeStep=1.0 / config.physics_hz,
            numSolverIterations=config.solver_iterations,
            deterministicOverlappingPairs=1,
        )
        c.changeDynamics(c.loadURDF("plane.urdf"), -1, lateralFriction=math.sqrt(friction))

    def weightless(self) -> None:
        """Gravity off: for robots on stands, whose limbs then bear no load."""
        pybullet.setGravity(0, 0, 0, physicsClientId=self.cid)

    def step(self) -> None:
        """One physics step of every robot in the arena (a `World` in it does its own `before_step` first)."""
        pybullet.stepSimulation(physicsClientId=self.cid)

    def close(self) -> None:
        """Disconnect the physics server."""
        pybullet.disconnect(physicsClientId=self.cid)


class World:
    """One robot on a flat floor: in a PyBullet world of its own, or (`arena`, `origin`) placed in an `Arena`
    that holds other robots too (the virtual lab's)."""

    FORWARD_YAW = -math.pi / 2  # core yaw that points the robot's forward axis (core +y) along world +x

    def __init__(
        self,
        geometry: Geometry,
        config: SimConfig,
        control_dt: float,
        arena: Arena | None = None,
        origin: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        substeps = config.physics_hz * control_dt
        if abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
            raise SettingsError(
                f"physics rate {config.physics_hz} Hz does not divide the control period {control_dt} s"
            )
        self.geometry, self.config, self.origin = geometry, config, origin
        self.substeps = int(round(substeps))
        self.owns_arena = arena is None
        self.arena = Arena(config, geometry.modules.friction) if arena is None else arena
        self.cid = self.arena.cid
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

    def on_stand(self, height_m: float) -> None:
        """The core lifted `height_m` above where it was placed and held there by a stiff fixed joint to the
        world: a calibration stand, on which the limbs move free of the floor."""
        c = self.client
        position, orientation = c.getBasePositionAndOrientation(self.robot)
        raised = [position[0], position[1], position[2] + height_m]
        stand = c.createConstraint(
            self.robot,
            -1,
            -1,
            -1,
            pybullet.JOINT_FIXED,
            [0, 0, 0],
            [0, 0, 0],
            raised,
            childFrameOrientation=orientation,
        )
        c.changeConstraint(stand, maxForce=1000.0)
        c.resetBasePositionAndOrientation(self.robot, raised, orientation)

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
            self.arena.close()


_CORNER_SIGNS = [(sx, sy, sz) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]


class _Client:
    """The pybullet module bound to one physics server (cheaper per call than pybullet_utils' BulletClient)."""

    def __init__(self, cid: int) -> None:
        self.cid = cid

    def __getattr__(self, name: str):
        bound = partial(getattr(pybullet, name), physicsClientId=self.cid)
        setattr(self, name, bound)  # resolve each function once
        return bound
