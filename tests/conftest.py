"""The real robotd process with the fake servo driver, for the firmware's process tests and the host tools'
end-to-end tests: a localhost TCP port with a token, and a serial line over ptys. And the synthetic walk
video (tests/scene.py) that several modules share, rendered once per test run.

Tests marked `slow` (long end-to-end runs: kill -9 loops, real-time trials, process pools and clusters) are
left out of the fast tier, `pytest -m "not slow"`; plain `pytest` runs them all."""

from __future__ import annotations

import contextlib
import json
import os
import re
import select
import socket
import subprocess
import sys
import threading
import tty
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import pytest

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "robotd-spider9.toml"
TOKEN = "a-shared-secret-of-the-lab-1234"


def request_fields(command: str) -> dict[str, tuple[str, object]]:
    """Each field of a contract request (`core.contract`): its kind (number, string, flag or object) and its
    default (`dataclasses.MISSING`: the field is required)."""
    import dataclasses
    import typing

    from robotctl.core.contract import COMMANDS

    schema = COMMANDS[command]
    hints = typing.get_type_hints(schema)
    out = {}
    for f in dataclasses.fields(schema):
        args = typing.get_args(hints[f.name]) or (hints[f.name],)
        kind = ("object" if any(dataclasses.is_dataclass(a) for a in args) else "flag" if bool in args
                else "number" if int in args or float in args else "string")
        out[f.name] = (kind, f.default)
    return out


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def robotd_config(state_dir: Path, tcp_port: int | None = None, serial: str | None = None, token: str | None = TOKEN,
                  interface: str = "127.0.0.1") -> Path:
    """robotd.toml from the example config: the fake driver (its pulses recorded to state_dir/pulses.json on
    exit), state in state_dir, and only the links asked for."""
    state_dir.mkdir(parents=True, exist_ok=True)
    text = EXAMPLE.read_text().replace('type = "pca9685"', f'type = "fake"\nrecord = "{state_dir / "pulses.json"}"')
    text = text.replace("[status]", '[status]\npin_factory = "mock"', 1)
    text = text.replace('state_dir = "/var/lib/robotd"', f'state_dir = "{state_dir}"')
    text = re.sub(r"\ntcp_port = .*", "" if tcp_port is None else f"\ntcp_port = {tcp_port}", text)
    text = text.replace('tcp_interface = "0.0.0.0"', f'tcp_interface = "{interface}"')
    text = re.sub(r"\nserial = .*", "" if serial is None else f'\nserial = "{serial}"', text)
    token_line = ""
    if token is not None:
        (state_dir / "robotd.token").write_text(token)
        token_line = f'\ntoken_file = "{state_dir / "robotd.token"}"'
    text = re.sub(r"\ntoken_file = .*", token_line, text)
    config = state_dir / "robotd.toml"
    config.write_text(text)
    return config


def start_robotd(config: Path, log: Path) -> subprocess.Popen:
    """The daemon process, once it says it is ready; its log (stderr) goes to `log`."""
    with log.open("w") as stderr:
        process = subprocess.Popen([sys.executable, "-m", "robotctl.firmware.daemon", "--config", str(config)],
                                   stdout=subprocess.PIPE, stderr=stderr, text=True)
    line = process.stdout.readline()
    assert "robotd ready" in line, log.read_text()
    return process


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
        entry = {"body": "spider9", "link": link or self.tcp_url, "token_file": str(self.token_file), "marker_id": 7, **fields}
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
    handle = Robotd(f"socket://127.0.0.1:{port}", modem.host_end, state / "robotd.token", state, process, state / "pulses.json", state / "robotd.log")
    yield handle
    if handle.process.poll() is None:  # still running (or the process a test started again): a test that
        handle.process.kill()          # checks the clean shutdown stops it itself, so no need to wait for one
        handle.process.wait(timeout=15)
    modem.close()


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
write_video(folder / "walk.mp4", arena(folder), truth_walk(WALK_REST_S, WALK_DURATION_S, WALK_FPS), WALK_FPS, WALK_OCCLUDED)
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
        process = subprocess.Popen([sys.executable, "-c", _RENDER_WALK, str(Path(__file__).resolve().parent), str(folder)],
                                   stdout=log, stderr=subprocess.STDOUT)
    yield folder, process
    if process.poll() is None:  # the run ended (or stopped) before a test needed the video
        process.kill()
        process.wait()


@pytest.fixture(scope="session")
def walk_video(_walk_video_rendering) -> Walk:
    """The overhead video of tests/scene.py's walk (scene.WALK_*), rendered once per test run for the
    tracker, scoring, trial and arena-calibration tests. Only read from it: a test that changes a scene's
    files makes its own (scene.write_arena into its tmp_path)."""
    from robotctl.calibration.arena import load_arena
    from scene import WALK_DURATION_S, WALK_FPS, WALK_REST_S, truth_walk

    folder, process = _walk_video_rendering
    assert process.wait(timeout=600) == 0, f"rendering the walk video failed:\n{(folder / 'render.log').read_text()}"
    truth = truth_walk(WALK_REST_S, WALK_DURATION_S, WALK_FPS)
    return Walk(folder, load_arena(folder / "arena.toml"), truth, folder / "walk.mp4")
