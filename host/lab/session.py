"""A running virtual lab: its folder's files (`files`), the arena (`LabWorld`, in a process of its own:
`arena_process`), the camera's and the calibration board's streams, one real robotd process per robot with the
`lab` servo backend (`supervisor`) and the status file (`status`); `running` finds, stops and resets the labs
that run.

Beside the files the robot tools read (`files`), the folder holds `lab.json` (this process and each robotd:
pids, ports, the camera's and the board's stream; written once the lab is ready - what a script waits for - and
removed when it stops), `status.json` (`status`) and each robot's log (`NAME/robotd.log`) and state
(`NAME/state/`).
"""

from __future__ import annotations

import os
import socket
import sys
import threading
from pathlib import Path

import numpy as np

from ...calibration.arena import load_arena
from ...calibration.camera import Intrinsics
from ...core.body import Body
from ...core.geometry import build_geometry
from ...core.modules import load_module_set
from ...sim.as_built import Gap, hidden_truth
from ...sim.simulator import SimConfig
from .arena_process import ArenaProcess
from .camera import CharucoFrames, VirtualCamera, overhead_pose
from .files import MAPPING, LabFiles
from .running import STATE, LabError, announce, holder, running_lab, withdraw, write_json
from .status import STATUS_S, StatusWriter
from .stream import MjpegServer
from .supervisor import Supervisor
from .world import RobotSpec

# The virtual camera: 1280x960, a barrel lens, tilted over the arena (host/lab/camera.py).
LENS = Intrinsics(
    np.array([[1000.0, 0.0, 639.5], [0.0, 1000.0, 479.5], [0.0, 0.0, 1.0]]),
    np.array([-0.2, 0.06, 0.0005, -0.0005, 0.0]),
    (1280, 960),
)
CAMERA_FPS = (
    25.0  # FFmpeg reports 25 for any MJPEG stream (it carries no rate); served at that, the recorded video plays true
)
CAMERA_PORT = 8181  # the board's stream is on the next port
BLUR_PX, NOISE = 0.7, 3.0


def robot_names(bodies: list[Body]) -> list[str]:
    """Robots are named after their bodies; a body asked for again gets -2, -3, ..."""
    names: list[str] = []
    for body in bodies:
        name, k = body.name, 1
        while name in names:
            k += 1
            name = f"{body.name}-{k}"
        names.append(name)
    return names


def lab_robots(names: list[str], bodies: list[Body], gap: Gap, seed: int) -> dict[str, RobotSpec]:
    """The arena's robots by name: each body with the lab's servo mappings and a hidden truth drawn from `gap`
    (robot i's from the seed [seed, i])."""
    modules = load_module_set(SimConfig().modules)
    robots = {}
    for i, (name, body) in enumerate(zip(names, bodies)):
        count, links = len(body.hinges), len(build_geometry(body, modules).links)
        truth = hidden_truth(count, links, gap, np.random.default_rng([seed, i]))
        robots[name] = RobotSpec(name, body, (MAPPING,) * count, truth, gap)
    return robots


class Lab:
    """`start()` builds the arena, writes the files and starts the robotd processes; `close()` ends them all:
    each robotd with SIGTERM (its servos to neutral, then relaxed), then the arena."""

    def __init__(
        self,
        folder: Path,
        bodies: list[tuple[Body, str]],
        gap: Gap,
        gap_name: str,
        board,
        seed: int = 0,
        camera_port: int = CAMERA_PORT,
        fps: float = CAMERA_FPS,
        stand: bool = False,
    ) -> None:
        """`bodies`: each body with what robotd.toml and robots.toml call it (a suite name or an absolute YAML path);
        `gap_name`: what the gap was given as (default, none or its file); `board`: the ChArUco board
        (cv2.aruco.CharucoBoard) the board stream shows; `camera_port`: the camera stream's
        (0: one the system picks, for the board's stream too); `stand`: the robots on stands (`LabWorld`)."""
        self.folder = folder.resolve()
        self.gap, self.gap_name, self.seed, self.stand, self.charuco = gap, gap_name, seed, stand, board
        self.camera_port, self.fps = camera_port, fps
        self.camera: MjpegServer | None = None
        self.board: MjpegServer | None = None
        self.put_back = (
            threading.Event()
        )  # set (by `robotctl lab reset`'s signal): the robots go back to their start places
        names = robot_names([b for b, _ in bodies])
        self.files = LabFiles(
            self.folder, lab_robots(names, [b for b, _ in bodies], gap, seed), dict(zip(names, (s for _, s in bodies)))
        )
        self.names, self.marker_ids = self.files.names, self.files.marker_ids
        self.world: ArenaProcess | None = None
        self.servo_ports: dict[str, int] = {}
        self.robotd = Supervisor()
        self.status = StatusWriter(self.folder)

    def start(self) -> None:
        """The streams' ports first (a port another lab holds fails at once, naming that lab), then the arena,
        the files and the robotd processes; `lab.json` last, once every robotd is ready. A start that fails
        ends what it started and removes what it wrote: the folder is as it was."""
        running = running_lab(self.folder)
        if running is not None:
            raise LabError(
                f"{self.folder}: a lab is already running there (pid {running['pid']}); "
                f"stop it first: robotctl lab stop --dir {self.folder}"
            )
        self._check_ports()
        existed = self.files.existing()
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            self._start_camera()
            self.world = ArenaProcess(list(self.files.robots.values()), stand=self.stand)
            self.servo_ports = self.world.start()
            announce(self._state())
            self.files.write_truth(self.gap_name, self.gap, self.seed)
            for name in self.names:
                self.robotd.start(name, self.files.home(name), self.files.write_robotd(name, self.servo_ports[name]))
                announce(self._state())  # its pid, before waiting: `lab stop` finds it even if this process dies now
            for name in self.names:
                self.robotd.wait_ready(name)
            self.files.write_registry(self.robotd.ports)
            self._write_status()
            state = self._state()
            announce(state)
            write_json(self.folder / STATE, state)  # ready
        except BaseException:
            self.close()
            self.files.remove_new(existed)
            raise

    @property
    def camera_url(self) -> str | None:
        return self.camera.url if self.camera is not None else None

    @property
    def board_url(self) -> str | None:
        return self.board.url if self.board is not None else None

    def _start_camera(self) -> None:
        """arena.toml and camera.toml (`LabFiles.write_camera`); the camera over the floor markers, served as an
        MJPEG stream of the arena as it is at each frame; and the ChArUco board held before the same lens at a
        sequence of poses, on the next port, for `robotctl calibrate camera`."""
        arena = load_arena(self.files.write_camera(LENS))
        camera = VirtualCamera(arena, LENS, overhead_pose(self.files.outline(), LENS), BLUR_PX, NOISE, self.seed)
        ids = self.marker_ids

        def frame() -> np.ndarray:  # served once a client watches, by then the arena runs
            return camera.render(*self.world.scene(ids))  # the poses of one instant, the rendering here

        board = CharucoFrames(LENS, self.charuco, seed=self.seed, blur_px=BLUR_PX, noise=NOISE)
        self.board_poses = board.poses
        for (attribute, port), frames in zip(self._stream_ports(), (frame, board)):
            try:
                setattr(self, attribute, MjpegServer(frames, port=port, fps=self.fps))
            except OSError as exc:
                raise _port_taken(attribute, port, exc) from None

    def _stream_ports(self) -> tuple[tuple[str, int], tuple[str, int]]:
        """The camera's port and the board's, the next (0: any free ones)."""
        return ("camera", self.camera_port), ("board", self.camera_port + 1 if self.camera_port else 0)

    def _check_ports(self) -> None:
        """The streams' ports are free (or 0), checked before anything is built or written."""
        for attribute, port in self._stream_ports():
            with socket.socket() as probe:
                probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the stream's server binds
                try:
                    probe.bind(("127.0.0.1", port))
                except OSError as exc:
                    raise _port_taken(attribute, port, exc) from None

    def _state(self) -> dict:
        """lab.json, and the lab's entry in the machine's list: its pids, ports and streams."""
        ports = {"camera": self.camera.port if self.camera else None, "board": self.board.port if self.board else None}
        ports.update({f"servo {name}": port for name, port in self.servo_ports.items()})
        ports.update({f"link {name}": port for name, port in self.robotd.ports.items()})
        return {
            "pid": os.getpid(),
            "folder": str(self.folder),
            "gap": self.gap_name,
            "seed": self.seed,
            "stand": self.stand,
            "camera": self.camera_url,
            "board": self.board_url,
            "ports": ports,
            "arena": {
                "pid": self.world.pid if self.world else None,
                "priority": self.world.priority if self.world else {},
            },
            "robots": {
                name: {
                    "body": self.files.body_specs[name],
                    "robotd_pid": p.pid,
                    "link_port": self.robotd.ports.get(name),
                    "servo_port": self.servo_ports.get(name),
                    "priority": self.robotd.priorities.get(name),
                }
                for name, p in self.robotd.processes.items()
            },
        }

    def _write_status(self) -> None:
        self.status.write(self.world.status(), self.camera, self.robotd)

    def close(self) -> None:
        """Every robotd stopped (SIGTERM; killed if it takes longer than STOP_S), then the arena; the last
        status.json written, lab.json removed."""
        self.robotd.stop()
        if self.world is not None:
            self._write_status()
        for stream in (self.camera, self.board):
            if stream is not None:
                stream.close()
        self.camera = self.board = None
        if self.world is not None:
            self.world.stop()
            self.world = None
        if self.robotd.processes or self.servo_ports:
            (self.folder / STATE).unlink(missing_ok=True)
        withdraw(os.getpid())

    def serve(self, stop: threading.Event) -> None:
        """Until `stop`: status.json every STATUS_S, and one line for a robotd that exits on its own."""
        reported: set[str] = set()
        while not stop.wait(STATUS_S):
            if self.put_back.is_set():
                self.put_back.clear()
                for name in self.names:
                    self.world.put_back(name)
            self._write_status()
            for name, code in self.robotd.exited().items():
                if name not in reported:
                    reported.add(name)
                    print(
                        f"robotd of {name} exited with status {code}; see {self.robotd.log(name)}",
                        file=sys.stderr,
                        flush=True,
                    )


def _port_taken(stream: str, port: int, exc: OSError) -> LabError:
    """A stream's port in use: by which lab, if a lab holds it."""
    other = holder(port)
    who = (
        f"the lab in {other['folder']} (pid {other['pid']}) holds it; stop that lab (robotctl lab stop --dir "
        f"{other['folder']}) or"
        if other
        else f"{exc.strerror};"
    )
    return LabError(
        f"the {stream} stream cannot listen on port {port}: {who} give another port with --camera-port "
        f"(the board's is the next; 0: any free ports)"
    )
