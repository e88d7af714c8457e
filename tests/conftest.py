"""The real robotd process with the fake servo driver, for the firmware's process tests and the host tools'
end-to-end tests: a localhost TCP port with a token, and a serial line over ptys. And the synthetic walk
video (tests/scene.py) that several modules share, rendered once per test run. And `robot`, the robot's
commands on the fake PCA9685 without a daemon. The plain helpers the test modules share are in tests/support.py.

The slow tier is measured, not hand-applied: every test that took more than SLOW_S on this machine, idle, as
tests/durations.json records (`pytest --store-durations` rewrites the entries of the tests it ran), is marked
`slow` and left out of the fast tier, `pytest -m "not slow"`; plain `pytest` runs them all. SLOW_S is 1 s, not 5:
the 1211 tests under 5 s took 310 s together, the 1108 under 1 s 90 s; with collection and the walk video's
rendering beside them the fast tier then took 2:16 (its bound is 3; under 1.5 s it took 3:06)."""

from __future__ import annotations

import contextlib
import json
import os
import select
import subprocess
import sys
import threading
import tty
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import pytest
from support import EXAMPLE, FakeClock, free_port, robotd_config, start_robotd

DURATIONS = Path(__file__).with_name("durations.json")
SLOW_S = 1.0


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--store-durations",
        action="store_true",
        help=f"record each test's seconds (setup, call, teardown) in {DURATIONS.name}, which marks the slow tier",
    )


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects by marker
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    measured = json.loads(DURATIONS.read_text()) if DURATIONS.exists() else {}
    for item in items:
        if measured.get(item.nodeid, 0.0) > SLOW_S:
            item.add_marker(pytest.mark.slow)


_SECONDS: dict[str, float] = {}  # this run's tests, setup + call + teardown


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    _SECONDS[report.nodeid] = _SECONDS.get(report.nodeid, 0.0) + report.duration


def pytest_sessionfinish(session: pytest.Session) -> None:
    if session.config.getoption("store_durations") and _SECONDS:
        measured = json.loads(DURATIONS.read_text()) if DURATIONS.exists() else {}
        measured |= {nodeid: round(seconds, 2) for nodeid, seconds in _SECONDS.items()}
        DURATIONS.write_text(json.dumps(dict(sorted(measured.items())), indent=0) + "\n")


class NullModem:
    """Two ptys joined like a null-modem cable: robotd opens one slave's path, the host the other's (each
    side opens a real tty device, as on the robot and the lab machine)."""

    def __init__(self) -> None:
        self.fds = [os.openpty(), os.openpty()]
        for master, slave in self.fds:
            tty.setraw(master)
            tty.setraw(slave)
        self.robot_end, self.host_end = (os.ttyname(slave) for _, slave in self.fds)
        self._closed = threading.Event()
        self._wake = os.pipe()  # close() writes to it, so the relay stops at once, not at its next poll
        self._thread = threading.Thread(target=self._relay, daemon=True)
        self._thread.start()

    def _relay(self) -> None:
        """Bytes from each master to the other, never blocking: a side that is slow to read (its tty buffer
        full) must not stop the relay from draining the other side, or both ends would wait on each other."""
        (a, _), (b, _) = self.fds
        other, pending = {a: b, b: a}, {a: bytearray(), b: bytearray()}  # bytes waiting to go to that fd
        for fd in other:
            os.set_blocking(fd, False)
        while not self._closed.is_set():
            readable, writable, _ = select.select([a, b, self._wake[0]], [fd for fd in other if pending[fd]], [], 0.2)
            for fd in readable:
                if fd in other:
                    with contextlib.suppress(BlockingIOError):
                        pending[other[fd]] += os.read(fd, 65536)
            for fd in writable:
                with contextlib.suppress(BlockingIOError):
                    del pending[fd][: os.write(fd, pending[fd])]

    def close(self) -> None:
        self._closed.set()
        os.write(self._wake[1], b"x")
        self._thread.join(timeout=5)
        for pair in [*self.fds, self._wake]:
            for fd in pair:
                os.close(fd)


@dataclass
class Robotd:
    tcp_url: str
    serial_url: str  # the host's end of the null modem; the serial line needs no token
    token_file: Path
    state_dir: Path
    process: subprocess.Popen
    record: Path  # the fake chip's pulses, written when robotd stops
    log: Path

    def registry(self, directory: Path, link: str | None = None, **fields) -> Path:
        """A robots.toml naming this robot (spider9-a, the default) on `link` (default: TCP), with its token
        file; `fields` override entry fields (None leaves one out)."""
        entry = {
            "body": "spider9",
            "link": link or self.tcp_url,
            "token_file": str(self.token_file),
            "marker_id": 7,
            **fields,
        }
        lines = ['default = "spider9-a"', "[robots.spider9-a]"]
        lines += [f"{key} = {json.dumps(value)}" for key, value in entry.items() if value is not None]
        path = directory / "robots.toml"
        path.write_text("\n".join(lines) + "\n")
        return path


@pytest.fixture(autouse=True)
def _an_empty_working_directory(tmp_path_factory, monkeypatch):
    """Every test runs in an empty folder of its own, so none sees or leaves what is in the folder pytest was
    started from (the README's main command leaves best.json, results.sqlite and report/ in the checkout)."""
    monkeypatch.chdir(tmp_path_factory.mktemp("cwd"))


@pytest.fixture
def quick_socket_close(monkeypatch):
    """pyserial's socket:// close sleeps 0.3 s ("in case of quick reconnects, give the server some time");
    robotd accepts at once, and the tests against it close links by the dozen, so in the test process the
    pause is skipped."""
    from serial.urlhandler import protocol_socket

    monkeypatch.setattr(protocol_socket, "time", SimpleNamespace(sleep=lambda seconds: None))


@pytest.fixture
def robotd(tmp_path, quick_socket_close):
    port, modem, state = free_port(), NullModem(), tmp_path / "robot"
    config = robotd_config(state, tcp_port=port, serial=modem.robot_end)
    process = start_robotd(config, state / "robotd.log")
    handle = Robotd(
        f"socket://127.0.0.1:{port}",
        modem.host_end,
        state / "robotd.token",
        state,
        process,
        state / "pulses.json",
        state / "robotd.log",
    )
    yield handle
    if handle.process.poll() is None:  # still running (or the process a test started again): a test that
        handle.process.kill()  # checks the clean shutdown stops it itself, so no need to wait for one
        handle.process.wait(timeout=15)
    modem.close()


@pytest.fixture
def robot(tmp_path):
    """The robot's command handler (firmware.robot.Robot) on the fake PCA9685 and mock pins, without a daemon;
    its pose hold on a FakeClock a test advances (trials still run on the wall clock)."""
    from gpiozero.pins.mock import MockFactory

    from robotctl.firmware.config import load_config
    from robotctl.firmware.robot import Robot
    from robotctl.firmware.servos.fake_pca9685 import FakeI2C, FakePCA9685

    text = EXAMPLE.read_text().replace('state_dir = "/var/lib/robotd"', f'state_dir = "{tmp_path}"')
    path = tmp_path / "robotd.toml"
    path.write_text(text)
    config = load_config(path)
    chip = FakePCA9685()
    pins = MockFactory()
    clock = FakeClock()  # the pose hold's time: a test advances it (trials still run on the wall clock)
    robot = Robot(config, config.servo_bank(i2c=FakeI2C(chip)), pin_factory=pins, clock=clock)
    clock.notify(robot.pose_hold.poke)  # the watchdog looks at its deadline whenever the clock moves
    # rad/s: the trials' ramps in and out take a tenth of the time (tests/test_firmware_loop.py checks the ramps)
    robot.loop.ramp_speed = 6.0
    robot.chip, robot.pins, robot.clock = chip, pins, clock
    yield robot
    robot.shutdown()
    pins.close()


@dataclass(frozen=True)
class Walk:
    folder: Path  # holds arena.toml (the scene's arena file) and walk.mp4; shared: tests must not change them
    scene: object  # the Arena
    truth: object  # the synthetic.GroundTruth of every frame
    video: Path


_RENDER_WALK = """
import sys
from pathlib import Path

sys.path.insert(0, sys.argv[1])
from scene import WALK_DURATION_S, WALK_FPS, WALK_OCCLUDED, WALK_REST_S, arena, truth_walk, write_video

folder = Path(sys.argv[2])
walk = truth_walk(WALK_REST_S, WALK_DURATION_S, WALK_FPS)
write_video(folder / "walk.mp4", arena(folder), walk, WALK_FPS, WALK_OCCLUDED)
"""


@pytest.fixture(scope="session", autouse=True)
def _walk_video_rendering(request, tmp_path_factory):
    """As the run begins, if any test of it uses `walk_video`, starts rendering the video in a process of its
    own: the tests before the first that needs it run meanwhile, on the other core."""
    if not any("walk_video" in getattr(item, "fixturenames", ()) for item in request.session.items):
        yield None
        return
    folder = tmp_path_factory.mktemp("walk")
    with (folder / "render.log").open("w") as log:
        process = subprocess.Popen(
            [sys.executable, "-c", _RENDER_WALK, str(Path(__file__).resolve().parent), str(folder)],
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    yield folder, process
    if process.poll() is None:  # the run ended (or stopped) before a test needed the video
        process.kill()
        process.wait()


@pytest.fixture(scope="session")
def walk_video(_walk_video_rendering) -> Walk:
    """The overhead video of tests/scene.py's walk (scene.WALK_*), rendered once per test run for the
    tracker, scoring, trial and arena-calibration tests. Only read from it: a test that changes a scene's
    files makes its own (scene.write_arena into its tmp_path)."""
    from scene import WALK_DURATION_S, WALK_FPS, WALK_REST_S, truth_walk

    from robotctl.calibration.arena import load_arena

    folder, process = _walk_video_rendering
    assert process.wait(timeout=600) == 0, f"rendering the walk video failed:\n{(folder / 'render.log').read_text()}"
    truth = truth_walk(WALK_REST_S, WALK_DURATION_S, WALK_FPS)
    return Walk(folder, load_arena(folder / "arena.toml"), truth, folder / "walk.mp4")
