"""The virtual lab's arena: one PyBullet world (DIRECT) holding every lab robot's body on one floor, stepped at
the simulator's physics rate on the wall clock, and one loopback servo socket per robot for its robotd's `lab`
servo backend (`firmware/servos/lab.py`).

The pulses a robotd sends become joint targets through the robot's hidden hardware truth (`sim.as_built.RobotTruth`):
each servo's neutral is off by an error and some servos are mounted the other way round, as on a
hand-assembled robot, so the physical servo turns to

    angle = direction_true * (pulse - (neutral + neutral_error_us)) * degrees_per_us

(clipped to the joint range), with `neutral` and `degrees_per_us` the robot's robotd.toml servo mappings,
through the gap's servo model (deadband, backlash, latency, torque-speed line); the body's friction and link
masses are the truth's too. The calibration robotd holds is what is supposed of those servos; the truth
stays here.

Threads: the physics thread owns every PyBullet call (under one lock, which the queries take too); each servo
socket's thread only records the latest command, which the physics thread applies before its next step.
"""

from __future__ import annotations

import contextlib
import logging
import math
import socket
import socketserver
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ...core.body import BRICK, CORE, HINGE, Body
from ...core.contract import Pulses, ServoHello, ServoRelax, servo_frame, servo_message
from ...core.errors import CommandError
from ...core.geometry import build_geometry
from ...core.modules import load_module_set
from ...core.protocol import REPLY, Decoder, Frame, TcpServer, encode
from ...core.pulses import ServoMapping
from ...sim.as_built import NONE, Gap, RobotTruth, TrueServos, vary
from ...sim.simulator import SimConfig
from ...sim.world import Arena, World
from .camera import Box, RobotMarker

log = logging.getLogger("robotctl.lab")

GREYS = {CORE: 215.0, BRICK: 150.0, HINGE: 185.0}  # the camera's grey level of a module's face lit head-on
SPACING_M = 1.5  # between robots' start positions, along world x
STAND_M = 0.3  # how high a stand holds a core above its place
MAX_LAG_S = 0.25  # physics further behind the wall clock than this gives up the lost time instead of racing
LATE_S = 0.02  # a physics step later than one control period counts as late


@dataclass(frozen=True)
class RobotSpec:
    """One lab robot: its name (robotd's `[driver] robot`), body, robotd.toml servo mappings, hidden truth and
    the gap it was drawn from (for the servo model)."""

    name: str
    body: Body
    mappings: tuple[ServoMapping, ...]
    truth: RobotTruth
    gap: Gap = NONE


@dataclass
class _Robot:
    spec: RobotSpec
    world: World
    servos: TrueServos  # the angles its servos really turn to for the pulses they are sent (the hidden truth)
    server: socketserver.ThreadingTCPServer | None = None
    connection: socket.socket | None = None  # the robotd's, while one is connected
    command: np.ndarray | str | None = None  # the latest pulses, or "relax", not yet applied
    relaxed: bool = True  # the servos start unpowered
    connected: bool = False
    pulses: list[float] = field(default_factory=list)  # the last pulses applied


class LabWorld:
    """The arena: `start()` opens the servo sockets and starts physics; `stop()` ends both."""

    def __init__(
        self,
        robots: Sequence[RobotSpec],
        config: SimConfig = SimConfig(),
        control_hz: float = 50.0,
        stand: bool = False,
    ) -> None:
        """`stand`: every robot's core held STAND_M above its place, limbs free and unloaded, as a robot is put on
        a calibration stand (no limb bears weight or touches the floor: gravity is off, for a long body's spine
        hinges could not hold the rest of it out straight, and would drag it on the floor; and a servo is
        calibrated where its load does not bend it)."""
        if not robots:
            raise ValueError("a lab needs at least one robot")
        names = [r.name for r in robots]
        if len(set(names)) != len(names):
            raise ValueError(f"lab robot names must differ: {names}")
        modules = load_module_set(config.modules)
        self.config, self.dt, self.stand = config, 1.0 / config.physics_hz, stand
        self.arena = Arena(config, modules.friction)
        if stand:
            self.arena.weightless()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.steps = self.late_steps = 0
        self.max_late_s = self.dropped_s = 0.0
        self.robots: dict[str, _Robot] = {}
        for i, spec in enumerate(robots):
            servos = spec.truth.servos
            if not len(spec.mappings) == len(servos) == len(spec.body.hinges):
                raise ValueError(
                    f"robot {spec.name}: {len(spec.body.hinges)} hinges, {len(spec.mappings)} servo mappings, "
                    f"{len(servos)} servo truths"
                )
            servo_config = spec.gap.servo_config(config, spec.mappings[0].degrees_per_us)
            world = World(
                build_geometry(spec.body, modules),
                servo_config,
                1.0 / control_hz,
                arena=self.arena,
                origin=(i * SPACING_M, 0.0),
            )
            vary(world, spec.truth)
            world.relax()  # unpowered until its robotd sends pulses
            if stand:
                world.on_stand(STAND_M)
            self.robots[spec.name] = _Robot(spec, world, TrueServos(spec.truth, spec.mappings, modules.hinge.range_rad))

    # --- running ----------------------------------------------------------------------------------------

    def start(self) -> dict[str, int]:
        """Open each robot's servo socket (loopback, a port the system chooses) and start physics: the ports."""
        for robot in self.robots.values():
            robot.server = _servo_server(self, robot)
            threading.Thread(
                target=robot.server.serve_forever, name=f"lab-servos-{robot.spec.name}", daemon=True
            ).start()
        self._thread = threading.Thread(target=self._run, name="lab-physics", daemon=True)
        self._thread.start()
        return self.ports

    @property
    def ports(self) -> dict[str, int]:
        return {name: r.server.server_address[1] for name, r in self.robots.items() if r.server is not None}

    def stop(self) -> None:
        """Close the servo sockets (a robotd still connected finds its arena gone), stop physics and the PyBullet
        server."""
        for robot in self.robots.values():
            if robot.server is not None:
                robot.server.shutdown()
                robot.server.server_close()
            if robot.connection is not None:
                with contextlib.suppress(OSError):  # it may have hung up at the same moment
                    robot.connection.shutdown(socket.SHUT_RDWR)
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        with self._lock:
            self.arena.close()

    def _run(self) -> None:
        """Physics steps due at t0 + k dt on the monotonic clock; a step found late runs at once, and a lag
        beyond MAX_LAG_S is given up (counted in `dropped_s`) rather than raced through."""
        t0, k = time.monotonic(), 0
        while not self._stop.is_set():
            due = t0 + k * self.dt
            now = time.monotonic()
            if now < due:
                self._stop.wait(due - now)
                continue
            late = now - due
            if late > MAX_LAG_S:
                t0 += late
                self.dropped_s += late
                late = 0.0
            self.late_steps += late > LATE_S
            self.max_late_s = max(self.max_late_s, late)
            with self._lock:
                for robot in self.robots.values():
                    self._apply(robot)
                    robot.world.before_step()
                self.arena.step()
            self.steps += 1
            k += 1

    def _apply(self, robot: _Robot) -> None:
        """The robot's latest servo command, if any, to its motors (under the lock)."""
        command, robot.command = robot.command, None
        if isinstance(command, str):
            robot.world.relax()
            robot.relaxed = True
        elif command is not None:
            robot.world.set_targets(robot.servos.angles(command))
            robot.pulses, robot.relaxed = command.tolist(), False

    def put_back(self, name: str) -> None:
        """The robot carried back to its start place, at rest (between trials); one on a stand stays there."""
        if self.stand:
            return
        with self._lock:
            self.robots[name].world.put_back()

    def _command(self, name: str, command: np.ndarray | str) -> None:
        self.robots[name].command = command

    # --- queries (for the lab's status file, the camera and the wizard) ---------------------------------------

    def core_pose(self, name: str) -> tuple[float, float, float, float]:
        """The robot's core x, y, z (m, world) and heading (rad)."""
        with self._lock:
            return self.robots[name].world.core_pose()

    def hinge_angles(self, name: str) -> list[float]:
        """The robot's true joint angles (rad), in hinge order."""
        with self._lock:
            return self.robots[name].world.joint_states()[0].tolist()

    def boxes(self) -> list[Box]:
        """Every robot's modules as the camera sees them: the simulator's geometry boxes, in the arena frame,
        posed by the link states now."""
        with self._lock:
            return self._boxes()

    def markers(self, marker_ids: dict[str, int]) -> list[RobotMarker]:
        """The robot marker of each robot in `marker_ids` (name -> ArUco id): at the centre of its core's top
        face, its height above the floor, turned with the core's heading."""
        with self._lock:
            return self._markers(marker_ids)

    def scene(self, marker_ids: dict[str, int]) -> tuple[list[Box], list[RobotMarker]]:
        """`boxes()` and `markers()` of one instant (one hold of the lock): what a camera frame renders."""
        with self._lock:
            return self._boxes(), self._markers(marker_ids)

    def _boxes(self) -> list[Box]:
        boxes = []
        for robot in self.robots.values():
            body = robot.spec.body
            for module_id, size, centre, rotation in robot.world.boxes():
                boxes.append(Box(size, centre, rotation, GREYS[body.module(module_id).kind]))
        return boxes

    def _markers(self, marker_ids: dict[str, int]) -> list[RobotMarker]:
        markers = []
        for name, marker_id in marker_ids.items():
            robot = self.robots[name]
            core_id = robot.spec.body.modules[0].id
            _, size, centre, rotation = next(b for b in robot.world.boxes() if b[0] == core_id)
            top = centre + rotation[:, 2] * size[2] / 2  # the core box's z is the core's up
            heading = robot.world.core_pose()[3]
            markers.append(RobotMarker(marker_id, float(top[0]), float(top[1]), heading, float(top[2])))
        return markers

    def relaxed(self, name: str) -> bool:
        """Whether the robot's servos are unpowered (at start, after `relax`, or once its robotd hung up)."""
        robot = self.robots[name]
        command = robot.command  # one not yet applied is applied within a physics step
        return isinstance(command, str) or (command is None and robot.relaxed)

    def timing(self) -> dict:
        """How well physics kept to the wall clock."""
        return {
            "steps": self.steps,
            "late_steps": self.late_steps,
            "max_late_s": round(self.max_late_s, 4),
            "dropped_s": round(self.dropped_s, 3),
            "late_means": f"more than {LATE_S:g} s behind the wall clock",
        }

    def status(self) -> dict:
        """What the lab shows of each robot (not the hidden truth): core pose, hinge angles, servo state."""
        robots = {}
        for name, robot in self.robots.items():
            x, y, z, yaw = self.core_pose(name)
            robots[name] = {
                "core": {"x": x, "y": y, "z": z, "heading_deg": math.degrees(yaw)},
                "hinges": dict(zip((h.id for h in robot.spec.body.hinges), self.hinge_angles(name))),
                "connected": robot.connected,
                "relaxed": self.relaxed(name),
                "pulses": robot.pulses,
            }
        return {"time": time.time(), "physics": self.timing(), "robots": robots}


def _servo_server(lab: LabWorld, robot: _Robot) -> socketserver.ThreadingTCPServer:
    """The robot's servo socket: a `hello` naming this robot and its hinge count is answered ok, then its
    `pulses` and `relax` frames become commands. A robotd that hangs up leaves its servos unpowered."""
    name, count = robot.spec.name, len(robot.spec.mappings)

    class Handler(socketserver.BaseRequestHandler):
        def handle(self) -> None:
            decoder, greeted = Decoder(), False
            try:
                while data := self.request.recv(65536):
                    for frame in decoder.feed(data):
                        if not isinstance(frame, Frame):
                            log.warning("%s: servo socket: bad frame (%s)", name, frame.reason)
                            continue
                        try:
                            message = servo_message(frame.message, f"{name}: servo socket")
                            _check(message, greeted, name, count)
                        except CommandError as exc:
                            log.warning("%s; closing it", exc)
                            if not greeted:
                                self.request.sendall(encode(REPLY, {"ok": False, "error": str(exc)}))
                            return
                        if not greeted:
                            greeted = robot.connected = True
                            robot.connection = self.request
                            self.request.sendall(encode(REPLY, {"ok": True}))
                        elif isinstance(message, ServoRelax):
                            lab._command(name, "relax")
                        elif isinstance(message, Pulses):
                            lab._command(name, np.array(message.pulses, dtype=float))
            except OSError as exc:
                log.info("%s: servo socket lost (%s)", name, exc)
            finally:
                if greeted:
                    robot.connected, robot.connection = False, None
                    lab._command(name, "relax")

    server = TcpServer(("127.0.0.1", 0), Handler)
    return server


def _check(message: ServoHello | Pulses | ServoRelax, greeted: bool, name: str, count: int) -> None:
    """What the contract cannot say of a servo message: hello first, for this socket's robot and its hinges."""
    where = f"{name}: servo socket"
    if not greeted:
        if not isinstance(message, ServoHello):
            raise CommandError(f"{where}: expected hello first, got {servo_frame(message)['cmd']!r}")
        if message.robot != name:
            raise CommandError(f"{where}: this socket is robot {name!r}'s, not {message.robot!r}")
        if message.hinges != count:
            raise CommandError(f"{where}: robot {name} has {count} hinges, hello says {message.hinges}")
    elif isinstance(message, Pulses) and len(message.pulses) != count:
        raise CommandError(f"{where}: pulses: expected {count} numbers, got {len(message.pulses)}")
    elif isinstance(message, ServoHello):
        raise CommandError(f"{where}: hello again (expected pulses or relax)")
