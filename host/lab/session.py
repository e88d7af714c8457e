"""A running virtual lab: its folder, the arena (`LabWorld`, in a process of its own: `arena_process`), the
camera's streams and one real robotd process per robot, with the `lab` servo backend. `running` finds, stops
and resets the labs that run.

The folder holds what the robot tools need, so they work verbatim from it as the current directory:
`robots.toml` (robots named after their bodies), `NAME.token`, and per robot `NAME/robotd.toml`, its state
(`NAME/state/`) and log (`NAME/robotd.log`). Also `lab.json` (this process and each robotd: pids, ports, the
camera's and the calibration board's stream; written once the lab is ready - what a script waits for - and
removed when it stops), `status.json` (each robot's core pose,
hinge angles and servo state, every STATUS_S: what a person looks at when straightening a limb) and
`.truth.json` (the gap and the hidden truth it drew: for tests and the reality-gap measurement, not shown by
robotctl).
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import tomli_w

from ...calibration.arena import load_arena
from ...calibration.camera import Intrinsics
from ...core.body import Body
from ...core.files import write_atomic
from ...core.geometry import build_geometry
from ...core.modules import load_module_set
from ...core.pulses import ServoMapping
from ...sim.as_built import Gap, hidden_truth, truth_document
from ...sim.simulator import SimConfig
from ..robots.registry import FILENAME
from .arena_process import ArenaProcess, raise_priority
from .camera import CharucoFrames, VirtualCamera, overhead_pose
from .running import STATE, STOP_S, LabError, announce, holder, running_lab, withdraw
from .stream import MjpegServer
from .world import SPACING_M, RobotSpec

STATUS, TRUTH = "status.json", ".truth.json"
ARENA, CAMERA = "arena.toml", "camera.toml"
MAPPING = ServoMapping(
    neutral_us=1500.0, min_us=800.0, max_us=2200.0, degrees_per_us=0.096
)  # every lab servo's [servo]
READY_S = 90.0  # for a robotd to get ready (a loaded machine imports numpy slowly)
READY = "robotd.ready.json"  # in each robot's folder: robotd writes it once it serves its link (`--ready-file`)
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
STATUS_S = 0.2
BLUR_PX, NOISE = 0.7, 3.0
# The robot marker's black square, a card on the core's top (robot i has ArUco id i), and the floor markers: 30 cm,
# so that from the camera that sees the whole arena (10.4 m up, 10.6-12.4 m from the robot) they span 24+ px, as
# the tracker needs (benchmarks/tracker.py: 59 of 60 frames found at 20 px, 4 of 60 at 11 px).
ROBOT_MARKER_M = 0.30
FLOOR_MARKER_M = 0.30
FLOOR_ID0 = 10  # the floor markers' first id (after the robots' ids)
# The floor markers' outline around the robots' start places (x = i * SPACING_M, y = 0): room for 60 s of every
# shipped gait (examples/gaits) toward its direction, with 15 % to spare: their simulated paths reach x -1.0
# to 6.0 m and y -5.6 to 1.3 m (babyB the furthest, at 6 m/min; a body's forward, the start heading, is a few
# degrees to 25 degrees right of +x, so the paths lean to -y).
BEHIND_M, AHEAD_M, LEFT_M, RIGHT_M = 1.2, 7.0, 2.0, 6.4
FLOOR_STEP_M = 1.7  # at most this between floor markers along the long edges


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
        self._camera_seen: tuple[float, int] | None = None  # (when, frames served) for the status's frame rate
        self._camera_fps: float | None = None
        self.names = robot_names([b for b, _ in bodies])
        self.marker_ids = {name: i for i, name in enumerate(self.names)}
        self.body_specs = dict(zip(self.names, (spec for _, spec in bodies)))
        specs = []
        modules = load_module_set(SimConfig().modules)
        for i, (name, (body, _)) in enumerate(zip(self.names, bodies)):
            count, links = len(body.hinges), len(build_geometry(body, modules).links)
            truth = hidden_truth(count, links, gap, np.random.default_rng([seed, i]))
            specs.append(RobotSpec(name, body, (MAPPING,) * count, truth, gap))
        self.specs = {s.name: s for s in specs}
        self.world: ArenaProcess | None = None
        self.processes: dict[str, subprocess.Popen] = {}
        self.ports: dict[str, int] = {}
        self.servo_ports: dict[str, int] = {}
        self.priorities: dict[str, dict] = {}  # each robotd's scheduling priority (`raise_priority`)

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
        existed = set(self.folder.iterdir()) if self.folder.is_dir() else None
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            self._start_camera()
            self.world = ArenaProcess(list(self.specs.values()), stand=self.stand)
            self.servo_ports = self.world.start()
            self._announce()
            self._write(
                TRUTH,
                {
                    "gap": self.gap_name,
                    "settings": asdict(self.gap),
                    "seed": self.seed,
                    "robots": {
                        name: truth_document(spec.truth, [h.id for h in spec.body.hinges])
                        for name, spec in self.specs.items()
                    },
                },
            )
            for name in self.names:
                self.processes[name] = self._start_robotd(name)
                self._announce()  # its pid, before waiting: `lab stop` finds it even if this process dies now
            for name in self.names:
                self.ports[name] = self._wait_ready(name)
            self._write_registry()
            self.write_status()
            state = self._state()
            announce(state)
            self._write(STATE, state)  # ready
        except BaseException:
            self.close()
            self._remove_new(existed)
            raise

    def _remove_new(self, existed: set[Path] | None) -> None:
        """What a failed start wrote in the folder (all of it, if the folder was new)."""
        if existed is None:
            shutil.rmtree(self.folder, ignore_errors=True)
            return
        for path in set(self.folder.iterdir()) - existed:
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)

    @property
    def camera_url(self) -> str | None:
        return self.camera.url if self.camera is not None else None

    @property
    def board_url(self) -> str | None:
        return self.board.url if self.board is not None else None

    def _start_camera(self) -> None:
        """arena.toml (floor markers around the robots) and camera.toml (the lens's true intrinsics); the camera
        over them, served as an MJPEG stream of the arena as it is at each frame; and the ChArUco board held
        before the same lens at a sequence of poses, on the next port, for `robotctl calibrate camera`."""
        write_atomic(self.folder / ARENA, self._arena_toml().encode())
        write_atomic(
            self.folder / CAMERA,
            (
                "# The virtual camera's true intrinsics, written by `robotctl lab`: no need to "
                "`robotctl calibrate camera`.\n" + LENS.to_toml()
            ).encode(),
        )
        arena = load_arena(self.folder / ARENA)
        camera = VirtualCamera(arena, LENS, overhead_pose(self._outline(), LENS), BLUR_PX, NOISE, self.seed)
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

    def _outline(self) -> np.ndarray:
        """The floor markers' corners (arena x, y, z = 0): what the camera must see."""
        half = FLOOR_MARKER_M / 2
        return np.array(
            [[x + dx, y + dy, 0.0] for _, x, y in self._floor() for dx in (-half, half) for dy in (-half, half)]
        )

    def _floor(self) -> list[tuple[int, float, float]]:
        """The floor markers (id, x, y): around the rectangle from BEHIND_M behind the first robot to AHEAD_M
        ahead of the last, LEFT_M to its left (+y) and RIGHT_M to its right, at most FLOOR_STEP_M apart."""
        x0, x1 = -BEHIND_M, (len(self.names) - 1) * SPACING_M + AHEAD_M
        xs = np.linspace(x0, x1, int(np.ceil((x1 - x0) / FLOOR_STEP_M)) + 1)
        ys = np.linspace(-RIGHT_M, LEFT_M, int(np.ceil((LEFT_M + RIGHT_M) / FLOOR_STEP_M)) + 1)[1:-1]
        places = [(x, y) for x in xs for y in (-RIGHT_M, LEFT_M)] + [(x, float(y)) for x in (x0, x1) for y in ys]
        first = max(FLOOR_ID0, len(self.names))
        return [(first + i, round(float(x), 3), round(float(y), 3)) for i, (x, y) in enumerate(places)]

    def _arena_toml(self) -> str:
        body = self.specs[self.names[0]].body
        modules = load_module_set(SimConfig().modules)
        top = -build_geometry(body, modules).lowest_point + modules.core.size[2] / 2  # the core's top, standing
        arena = {
            "dictionary": "DICT_APRILTAG_36h11",
            "camera": CAMERA,
            "max_speed_m_s": 0.5,
            "robot_marker": {
                "id": 0,
                "size_m": ROBOT_MARKER_M,
                "height_m": round(top, 4),
            },  # on the core's top, top edge forward
            "floor_marker": [{"id": i, "x": x, "y": y, "size_m": FLOOR_MARKER_M} for i, x, y in self._floor()],
        }
        return (
            "# The virtual lab's arena, written by `robotctl lab`: the floor markers the virtual camera sees and "
            "the robot\n# marker on each core's top (the registry's marker_id gives each robot's id); camera: the "
            "lens's true intrinsics.\n" + tomli_w.dumps(arena)
        )

    def _start_robotd(self, name: str) -> subprocess.Popen:
        home = self.folder / name
        home.mkdir(exist_ok=True)
        token = self.folder / f"{name}.token"
        if not token.exists():
            write_atomic(token, secrets.token_urlsafe(32).encode())
        config = home / "robotd.toml"
        write_atomic(config, self._robotd_toml(name, token).encode())
        with (home / "robotd.log").open("w") as log:
            # A session of its own: a Ctrl-C in the lab's terminal reaches the lab, which stops robotd in order.
            (home / READY).unlink(missing_ok=True)
            process = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "robotctl.firmware.daemon",
                    "--config",
                    str(config),
                    "--ready-file",
                    str(home / READY),
                ],
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        self.priorities[name] = raise_priority(process.pid)
        return process

    def _robotd_toml(self, name: str, token: Path) -> str:
        count = len(self.specs[name].body.hinges)
        config = {
            "name": name,
            "body": self.body_specs[name],
            "state_dir": str(self.folder / name / "state"),
            "driver": {
                "type": "lab",
                "channels": list(range(count)),
                "address": f"127.0.0.1:{self.servo_ports[name]}",
                "robot": name,
            },
            "servo": asdict(MAPPING),
            "status": {"pin_factory": "mock"},
            "link": {
                "tcp_port": 0,
                "tcp_interface": "127.0.0.1",
                "token_file": str(token),
            },  # a free port, in the ready file
            "realtime": {"priority": 0, "lock_memory": False},
        }  # a lab machine shares its cpus: no SCHED_FIFO, no locked memory
        return (
            f"# robotd of the virtual robot {name}, written by `robotctl lab`: its servos are the lab arena's.\n"
            + tomli_w.dumps(config)
        )

    def _wait_ready(self, name: str) -> int:
        """The robotd's TCP port, once it has written its ready file; its log's tail if it exits or takes too long."""
        ready, log, process = self.folder / name / READY, self.folder / name / "robotd.log", self.processes[name]
        deadline = time.monotonic() + READY_S
        while time.monotonic() < deadline:
            if ready.exists():
                return int(json.loads(ready.read_text())["tcp_port"])
            if process.poll() is not None:
                raise LabError(
                    f"robotd of {name} exited with status {process.returncode} before it was ready; "
                    f"{log}:\n{_tail(log.read_text())}"
                )
            time.sleep(0.1)
        raise LabError(f"robotd of {name} did not get ready in {READY_S:g} s; {log}:\n{_tail(log.read_text())}")

    def _write_registry(self) -> None:
        robots = {
            name: {
                "body": self.body_specs[name],
                "link": f"socket://127.0.0.1:{self.ports[name]}",
                "token_file": f"{name}.token",
                "marker_id": self.marker_ids[name],
            }
            for name in self.names
        }
        text = "# The virtual lab's robots, written by `robotctl lab`: run robotctl from this folder.\n"
        write_atomic(
            self.folder / FILENAME, (text + tomli_w.dumps({"default": self.names[0], "robots": robots})).encode()
        )

    def _state(self) -> dict:
        """lab.json, and the lab's entry in the machine's list: its pids, ports and streams."""
        ports = {"camera": self.camera.port if self.camera else None, "board": self.board.port if self.board else None}
        ports.update({f"servo {name}": port for name, port in self.servo_ports.items()})
        ports.update({f"link {name}": port for name, port in self.ports.items()})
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
                    "body": self.body_specs[name],
                    "robotd_pid": p.pid,
                    "link_port": self.ports.get(name),
                    "servo_port": self.servo_ports.get(name),
                    "priority": self.priorities.get(name),
                }
                for name, p in self.processes.items()
            },
        }

    def _announce(self) -> None:
        announce(self._state())

    def write_status(self) -> None:
        """status.json: what the lab shows of its robots now, and whether each robotd runs."""
        status = self.world.status()
        if self.camera is not None:  # frames served over the last second or so
            now, count = time.monotonic(), self.camera.count
            if self._camera_seen is None or now - self._camera_seen[0] >= 1.0:
                if self._camera_seen is not None:
                    self._camera_fps = round((count - self._camera_seen[1]) / (now - self._camera_seen[0]), 1)
                self._camera_seen = (now, count)
            status["camera"] = {"url": self.camera.url, "frames": count, "fps": self._camera_fps}
        for name, robot in status["robots"].items():
            process = self.processes.get(name)
            robot["robotd"] = "running" if process is not None and process.poll() is None else "stopped"
        self._write(STATUS, status)

    def _write(self, name: str, data: dict) -> None:
        write_atomic(self.folder / name, (json.dumps(data, indent=2) + "\n").encode())

    def exited(self) -> dict[str, int]:
        """The robotd processes that have exited on their own, with their status."""
        return {name: p.returncode for name, p in self.processes.items() if p.poll() is not None}

    def close(self) -> None:
        """Every robotd stopped (SIGTERM; killed if it takes longer than STOP_S), then the arena; the last
        status.json written, lab.json removed."""
        for process in self.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        for process in self.processes.values():
            try:
                process.wait(timeout=STOP_S)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        if self.world is not None:
            self.write_status()
        for stream in (self.camera, self.board):
            if stream is not None:
                stream.close()
        self.camera = self.board = None
        if self.world is not None:
            self.world.stop()
            self.world = None
        if self.processes or self.servo_ports:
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
            self.write_status()
            for name, code in self.exited().items():
                if name not in reported:
                    reported.add(name)
                    print(
                        f"robotd of {name} exited with status {code}; see {self.folder / name / 'robotd.log'}",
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


def _tail(text: str, lines: int = 10) -> str:
    return "\n".join(text.splitlines()[-lines:])
