"""The files a virtual lab writes in its folder: what the robot tools read, so that they work verbatim from it as
the current directory.

`robots.toml` (robots named after their bodies, each with its link and marker id), `NAME.token`, per robot
`NAME/robotd.toml` (its servos the arena's, its state in `NAME/state/`); `arena.toml` (the floor markers around
the robots' start places, the robot marker on each core's top) and `camera.toml` (the virtual lens's true
intrinsics); `.truth.json` (the gap and the hidden truth it drew: for tests and the reality-gap measurement, not
shown by robotctl).
"""

from __future__ import annotations

import secrets
import shutil
from dataclasses import asdict
from pathlib import Path

import numpy as np
import tomli_w

from ...calibration.camera import Intrinsics
from ...core.files import write_atomic
from ...core.geometry import build_geometry
from ...core.modules import load_module_set
from ...core.pulses import ServoMapping
from ...sim.as_built import Gap, truth_document
from ...sim.simulator import SimConfig
from ..robots.registry import FILENAME
from .running import write_json
from .world import SPACING_M, RobotSpec

TRUTH, ARENA, CAMERA = ".truth.json", "arena.toml", "camera.toml"
MAPPING = ServoMapping(
    neutral_us=1500.0, min_us=800.0, max_us=2200.0, degrees_per_us=0.096
)  # every lab servo's [servo]
# The robot marker's black square, a card on the core's top (robot i has ArUco id i), 30 cm, and the floor markers,
# 36 cm, so that from the camera that sees the whole arena (11.3 m up) the robot's spans 19.6+ px anywhere in the
# box the shipped gaits' paths span, the floor markers' 22.8+ px, as the tracker needs (benchmarks/tracker.py: 59
# of 60 frames found at 20 px, 4 of 60 at 11 px).
ROBOT_MARKER_M = 0.30
FLOOR_MARKER_M = 0.36
FLOOR_ID0 = 10  # the floor markers' first id (after the robots' ids)
# The floor markers' outline around the robots' start places (x = i * SPACING_M, y = 0): room for 60 s of every
# shipped gait (examples/gaits) toward its direction, with 15 % to spare: their 60-s paths, nominally and on each
# one's fastest validation robot, reach x -0.3 to 5.7 m and y -5.1 to 2.7 m (`scripts/gait_library.py reach`; a
# body's forward, the start heading, is a few degrees to 25 degrees right of +x, so the paths lean to -y).
BEHIND_M, AHEAD_M, LEFT_M, RIGHT_M = 1.2, 7.0, 3.2, 5.9
FLOOR_STEP_M = 1.7  # at most this between floor markers along the long edges


class LabFiles:
    """The lab's folder and the files in it: `robots` (name -> the arena's robot, in marker id order) with what
    robotd.toml and robots.toml call each one's body (`body_specs`: a suite name or an absolute YAML path)."""

    def __init__(self, folder: Path, robots: dict[str, RobotSpec], body_specs: dict[str, str]) -> None:
        self.folder, self.robots, self.body_specs = folder, robots, body_specs
        self.names = list(robots)
        self.marker_ids = {name: i for i, name in enumerate(self.names)}

    def home(self, name: str) -> Path:
        """Robot `name`'s own folder: its robotd.toml, state and log."""
        return self.folder / name

    def existing(self) -> set[Path] | None:
        """What the folder holds now (None: there is no folder yet), for `remove_new`."""
        return set(self.folder.iterdir()) if self.folder.is_dir() else None

    def remove_new(self, existed: set[Path] | None) -> None:
        """What was written in the folder since `existing()` said `existed` (all of it, if the folder was new)."""
        if existed is None:
            shutil.rmtree(self.folder, ignore_errors=True)
            return
        for path in set(self.folder.iterdir()) - existed:
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)

    # --- the camera's ----------------------------------------------------------------------------------------

    def write_camera(self, lens: Intrinsics) -> Path:
        """arena.toml (floor markers around the robots) and camera.toml (the lens's true intrinsics): arena.toml's
        path."""
        write_atomic(self.folder / ARENA, self._arena_toml().encode())
        write_atomic(
            self.folder / CAMERA,
            (
                "# The virtual camera's true intrinsics, written by `robotctl lab`: no need to "
                "`robotctl calibrate camera`.\n" + lens.to_toml()
            ).encode(),
        )
        return self.folder / ARENA

    def outline(self) -> np.ndarray:
        """The floor markers' corners (arena x, y, z = 0): what the camera must see."""
        return outline(floor_markers(len(self.names)))

    def _arena_toml(self) -> str:
        body = self.robots[self.names[0]].body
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
            "floor_marker": [
                {"id": i, "x": x, "y": y, "size_m": FLOOR_MARKER_M} for i, x, y in floor_markers(len(self.names))
            ],
        }
        return (
            "# The virtual lab's arena, written by `robotctl lab`: the floor markers the virtual camera sees and "
            "the robot\n# marker on each core's top (the registry's marker_id gives each robot's id); camera: the "
            "lens's true intrinsics.\n" + tomli_w.dumps(arena)
        )

    # --- the robots' -----------------------------------------------------------------------------------------

    def write_truth(self, gap_name: str, gap: Gap, seed: int) -> None:
        """.truth.json: the gap (`gap_name`: as it was given) and each robot's hidden truth drawn from it."""
        write_json(
            self.folder / TRUTH,
            {
                "gap": gap_name,
                "settings": asdict(gap),
                "seed": seed,
                "robots": {
                    name: truth_document(spec.truth, [h.id for h in spec.body.hinges])
                    for name, spec in self.robots.items()
                },
            },
        )

    def write_robotd(self, name: str, servo_port: int) -> Path:
        """The robot's folder, its token (kept if it has one: the robot's own secret) and robotd.toml, its servos
        the arena's at `servo_port`: robotd.toml's path."""
        home = self.home(name)
        home.mkdir(exist_ok=True)
        token = self.folder / f"{name}.token"
        if not token.exists():
            write_atomic(token, secrets.token_urlsafe(32).encode())
        config = home / "robotd.toml"
        write_atomic(config, self._robotd_toml(name, token, servo_port).encode())
        return config

    def _robotd_toml(self, name: str, token: Path, servo_port: int) -> str:
        count = len(self.robots[name].body.hinges)
        config = {
            "name": name,
            "body": self.body_specs[name],
            "state_dir": str(self.home(name) / "state"),
            "driver": {
                "type": "lab",
                "channels": list(range(count)),
                "address": f"127.0.0.1:{servo_port}",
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

    def write_registry(self, link_ports: dict[str, int]) -> None:
        """robots.toml: each robot's body, link (its robotd's port), token and marker id; the first the default."""
        robots = {
            name: {
                "body": self.body_specs[name],
                "link": f"socket://127.0.0.1:{link_ports[name]}",
                "token_file": f"{name}.token",
                "marker_id": self.marker_ids[name],
            }
            for name in self.names
        }
        text = "# The virtual lab's robots, written by `robotctl lab`: run robotctl from this folder.\n"
        write_atomic(
            self.folder / FILENAME, (text + tomli_w.dumps({"default": self.names[0], "robots": robots})).encode()
        )


def floor_markers(robots: int) -> list[tuple[int, float, float]]:
    """The floor markers (id, x, y) of a lab of `robots`: around the rectangle from BEHIND_M behind the first
    robot's start to AHEAD_M ahead of the last's, LEFT_M to its left (+y) and RIGHT_M to its right, at most
    FLOOR_STEP_M apart."""
    x0, x1 = -BEHIND_M, (robots - 1) * SPACING_M + AHEAD_M
    xs = np.linspace(x0, x1, int(np.ceil((x1 - x0) / FLOOR_STEP_M)) + 1)
    ys = np.linspace(-RIGHT_M, LEFT_M, int(np.ceil((LEFT_M + RIGHT_M) / FLOOR_STEP_M)) + 1)[1:-1]
    places = [(x, y) for x in xs for y in (-RIGHT_M, LEFT_M)] + [(x, float(y)) for x in (x0, x1) for y in ys]
    first = max(FLOOR_ID0, robots)
    return [(first + i, round(float(x), 3), round(float(y), 3)) for i, (x, y) in enumerate(places)]


def outline(markers: list[tuple[int, float, float]], size_m: float = FLOOR_MARKER_M) -> np.ndarray:
    """The corners (arena x, y, z = 0) of square markers of `size_m` centred at `markers`' (id, x, y)."""
    half = size_m / 2
    return np.array([[x + dx, y + dy, 0.0] for _, x, y in markers for dx in (-half, half) for dy in (-half, half)])
