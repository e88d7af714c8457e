"""Plain helpers and constants the test modules share (fixtures are in tests/conftest.py): one place, so that
no test module imports another. The synthetic overhead scene is the one exception, tests/scene.py: it pulls in
OpenCV and the tracker, and conftest renders its walk video from it in a process of its own.

- robotd: its token, free ports, robotd.toml from the example config, the daemon started, a request's fields;
- `wait_until`, the one polling helper;
- controllers and uploads for the robot and the links;
- `FakeClock`, a simulated clock;
- learners: an executor handing out given futures, a store interrupted once, outcomes a learner is told, a
  learning run on the command line;
- the servo wizard on a pty, a cuttable cable to robotd, the chip's pulses;
- the virtual lab started, and killed after a failed test.
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
import os
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from typing import TypeVar

import numpy as np
import pexpect

from robotctl.core.body import load_body
from robotctl.core.contract import CalibrationInForce, GetCalibration
from robotctl.core.controller import Controller
from robotctl.core.modules import load_module_set
from robotctl.core.topology import topology
from robotctl.host.robots.link import Link, connect
from robotctl.host.robots.registry import load_registry
from robotctl.sim.learning.store import Store

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "robotd-spider9.toml"
T = TypeVar("T")


# --- polling -------------------------------------------------------------------------------------------------


def wait_until(condition: Callable[[], T], timeout: float = 10.0, what: str | None = None) -> T:
    """Polls `condition` until it returns something true, or `timeout` (generous: these waits are not what the
    tests check) runs out. Returns that value, or on a timeout the last (false) one - or, given `what`, fails
    the test naming what did not happen."""
    deadline = time.monotonic() + timeout
    while not (value := condition()):
        if time.monotonic() > deadline:
            if what is not None:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}")
            return value
        time.sleep(0.02)
    return value


# --- robotd --------------------------------------------------------------------------------------------------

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
        kind = (
            "object"
            if any(dataclasses.is_dataclass(a) for a in args)
            else "flag"
            if bool in args
            else "number"
            if int in args or float in args
            else "string"
        )
        out[f.name] = (kind, f.default)
    return out


def free_port() -> int:
    """A TCP port free on localhost now (for a robotd or a proxy to listen on)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def robotd_config(
    state_dir: Path,
    tcp_port: int | None = None,
    serial: str | None = None,
    token: str | None = TOKEN,
    interface: str = "127.0.0.1",
) -> Path:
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
        process = subprocess.Popen(
            [sys.executable, "-m", "robotctl.firmware.daemon", "--config", str(config)],
            stdout=subprocess.PIPE,
            stderr=stderr,
            text=True,
        )
    line = process.stdout.readline()
    assert "robotd ready" in line, log.read_text()
    return process


# --- controllers and uploads ---------------------------------------------------------------------------------


def random_controller(
    body: str = "spider9",
    seed: int = 1,
    direction: float = -20.0,
    modules: str | None = None,
    provenance: dict | None = None,
) -> Controller:
    """A valid controller for tests that need one: uniform random weights in the learners' range, for a body."""
    topo = topology(load_body(body))
    weights = np.random.default_rng(seed).uniform(-1.5, 1.5, topo.n_weights)
    return Controller(topo, weights, direction, load_module_set(modules).hinge.range_rad, provenance=provenance or {})


def controller_bytes(body: str = "spider9", direction: float = -20.0, seed: int = 1) -> bytes:
    """A random controller's file as an upload sends it, with the sim fitness a learning run gives it."""
    return random_controller(body, seed, direction, provenance={"sim_fitness": 0.5}).dumps().encode()


def upload(robot, name: str, data: bytes, chunk: int = 700, sha: str | None = None) -> dict | None:
    """`data` stored on the robot (tests/conftest.py's `robot`) in `chunk`-byte uploads; the last reply."""
    sha = sha or hashlib.sha256(data).hexdigest()
    pieces = [data[i : i + chunk] for i in range(0, len(data), chunk)] or [b""]
    reply = None
    for index, piece in enumerate(pieces):
        reply = robot.handle(
            {
                "id": index,
                "cmd": "upload",
                "name": name,
                "sha256": sha,
                "index": index,
                "data": base64.b64encode(piece).decode(),
                "last": index == len(pieces) - 1,
            }
        )
    return reply


def link(url: str) -> Link:
    """The host's link without retries, so that no lost reply is hidden."""
    return Link(url, timeout=10, retries=0)


HINGE = "Leg00Joint"  # a hinge of spider9, for requests that name one
VALID = {  # a request of each command with fields that pass (one field is then spoilt)
    "auth": {"hmac": "0" * 64},
    "upload": {"name": "fuzzed", "sha256": "0" * 64, "index": 0, "data": "", "last": True},
    "delete": {"name": "no-such-controller"},
    "get": {"name": "no-such-controller"},
    "start": {"direction": 40, "duration": 1, "delay": 0, "heartbeat": True},
    "steer": {"signal": 0.5},
    "log": {"offset": 0, "arrays": False},
    "set_calibration": {"calibration": {"servos": {}}},
    "set_pulse": {"hinge": HINGE, "pulse_us": 1500},
}


# --- a simulated clock ---------------------------------------------------------------------------------------


class FakeClock:
    """A simulated clock for the tests that need time to pass but not to wait for it.

    `FakeClock` is the `clock=` of `ControlLoop` (`now()`, `sleep_until(deadline, stop)`) and, called as a
    function, the `clock` of `PoseHold`. Time moves only when the loop sleeps (`sleep_until` jumps to the
    deadline) or a test calls `advance`. Things that happen "after 0.5 s" (a stop request, a failing bus) are
    scheduled on the simulated time with `at`/`after` and run in the thread that moves the clock, right after it
    reaches their time - so a trial on a fake clock is deterministic and runs as fast as the CPU allows.

    Single-threaded by design: a stop set from another thread while the loop waits on a fake clock would
    never be seen as time passing."""

    def __init__(self, start: float = 1000.0) -> None:
        self.t = start
        self._events: list[tuple[float, int, Callable[[], None]]] = []
        self._watchers: list[Callable[[], None]] = []

    def now(self) -> float:
        return self.t

    __call__ = now  # PoseHold takes a plain function returning the time

    def at(self, when: float, action: Callable[[], None]) -> None:
        """Run `action` once the clock reaches `when`."""
        self._events.append((when, len(self._events), action))
        self._events.sort()

    def after(self, seconds: float, action: Callable[[], None]) -> None:
        self.at(self.t + seconds, action)

    def notify(self, watcher: Callable[[], None]) -> None:
        """Call `watcher` every time the clock moves (e.g. `PoseHold.poke`, so the watchdog looks again)."""
        self._watchers.append(watcher)

    def advance(self, seconds: float) -> None:
        self._move_to(self.t + seconds)

    def sleep_until(self, deadline: float, stop: threading.Event) -> None:
        if stop.is_set():
            return
        if deadline > self.t:
            self._move_to(deadline)

    def _move_to(self, when: float) -> None:
        while self._events and self._events[0][0] <= when:  # due events, in order, each at its own time
            due, _, action = self._events.pop(0)
            self.t = max(self.t, due)
            action()
        self.t = max(self.t, when)
        for watcher in self._watchers:
            watcher()


# --- learners ------------------------------------------------------------------------------------------------
# Ctrl-C landing inside a run's bookkeeping: an executor handing out given futures, and a store whose first
# write is interrupted (its transaction rolled back, as a KeyboardInterrupt inside it leaves it).


def finished(result: dict) -> Future:
    """A future already done, with `result`."""
    future: Future = Future()
    future.set_result(result)
    return future


class GivenPool:
    """Each `submit` returns the next of `futures`, whatever it is asked to run."""

    def __init__(self, futures: list[Future]) -> None:
        self.futures = list(futures)

    def submit(self, fn, task) -> Future:
        return self.futures.pop(0)


class InterruptedStore(Store):
    calls = 0

    def add_evaluations(self, rows) -> None:
        self.calls += 1
        if self.calls == 1:
            raise KeyboardInterrupt  # as if it landed inside; the transaction rolled back
        super().add_evaluations(rows)


# What a learner is told in tests whose objective is a fitness: the fitness itself, or (a learner told outcomes)
# an outcome with that fitness toward 0 degrees: straight ahead, or straight back for a negative one.


def outcomes(values) -> np.ndarray:
    """(ahead, left, path length) rows whose fitness toward 0 degrees is `values` (to 1e-9)."""
    v = np.asarray(values, dtype=float)
    ahead = np.where(v >= 0, v, v * (math.pi + 1.0))  # backwards: the fitness is -|D| / (pi + 1)
    return np.column_stack([ahead, np.zeros_like(v), np.abs(ahead)])


def told(learner, values) -> np.ndarray:
    return outcomes(values) if learner.told_outcomes else np.asarray(values, dtype=float)


def learn_json(db: Path, body: str, evaluations: int, duration: float, *options: str) -> dict | list:
    """`robotctl learn BODY ... --json` on one worker, its controller beside the database, as parsed JSON."""
    from click.testing import CliRunner

    from robotctl.host.cli import cli

    result = CliRunner().invoke(
        cli,
        [
            "learn",
            body,
            *options,
            "--evaluations",
            str(evaluations),
            "--duration",
            f"{duration:g}",
            "--workers",
            "1",
            "--db",
            str(db),
            "-o",
            str(db.with_suffix(".json")),
            "--force",
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


# --- the servo wizard, a cable to robotd, the chip's pulses ------------------------------------------------


HINGES = [
    "Leg00Joint",
    "Leg01Joint",
    "Leg10Joint",
    "Leg11Joint",
    "Leg20Joint",
    "Leg21Joint",
    "Leg30Joint",
    "Leg31Joint",
]
NEUTRAL = {h: 1510.0 if h == "Leg01Joint" else 1533.0 for h in HINGES}  # examples/robotd-spider9.toml
RIGHT, LEFT, ENTER = "\x1b[C", "\x1b[D", "\r"
STEP = {"+": 10, RIGHT: 10, "-": -10, LEFT: -10, "]": 1, "[": -1}
CHIP_US = 5.0  # one count of the PCA9685's 12-bit pulse at 50 Hz is 4.9 us


class Wizard:
    """One `robotctl calibrate servos` process on a pty, and the keys of a session, each sent only once
    the wizard shows it has taken the one before."""

    def __init__(self, registry, *args) -> None:
        self.child = pexpect.spawn(
            sys.executable,
            ["-m", "robotctl.host", "calibrate", "servos", "--registry", str(registry), *args],
            cwd=str(registry.parent),
            encoding="utf-8",
            timeout=60,
        )

    def expect(self, text: str) -> None:
        self.child.expect_exact(text)

    def expect_row(self, *cells: str) -> None:
        """A row of the summary table, whatever the column widths."""
        self.child.expect(r"\s+".join(re.escape(cell) for cell in cells))

    def hinge(
        self,
        number: int,
        hinge: str,
        nudges: str | list[str] = (),
        offset: float = 0.0,
        direction: str = "y",
        limits: tuple[list[str], list[str]] | None = None,
        total: int = 8,
    ) -> None:
        """Nudge hinge `number` from its current `offset` by `nudges`, answer the direction check, then set
        the limits (keys from the neutral to each end) or keep them (Enter)."""
        self.expect(f"[{number}/{total}] {hinge} - ")
        self.expect(f"offset {offset:+g} us")
        for key in nudges:
            offset += STEP[key]
            self.child.send(key)
            self.expect(f"offset {offset:+g} us")
        self.child.send(ENTER)
        self.expect("Did it? [y/n]")
        self.child.send(direction)
        self.expect("set them? [y/N]")
        if limits is None:
            self.child.send(ENTER)
            return
        self.child.send("y")
        for end, keys in zip(("min", "max"), limits):
            self.expect(f"safe {end} pulse")
            for key in keys:
                self.child.send(key)
                self.expect(f"safe {end} pulse")
            self.child.send(ENTER)

    def finish(self, answer: str = "y") -> int:
        self.expect("Write this calibration to spider9-a? [y/n]")
        self.child.send(answer)
        return self.exit()

    def exit(self) -> int:
        self.child.expect(pexpect.EOF)
        self.child.close()
        return self.child.exitstatus

    @property
    def output(self) -> str:
        return self.child.before


def stored(robotd, tmp_path) -> CalibrationInForce:
    """What robotd holds, asked over a fresh connection: get_calibration's reply."""
    (directory := tmp_path / "check").mkdir(exist_ok=True)
    with connect(load_registry(robotd.registry(directory)).robot(None)) as link:
        return link.send(GetCalibration())


def width_at(history: list, channel: int, moment: float) -> float:
    """The channel's pulse width at `moment` (time.monotonic, the clock the fake chip stamps with)."""
    widths = [w for t, c, w in history if c == channel and t <= moment]
    return widths[-1] if widths else 0.0


class Cable:
    """A TCP proxy in front of robotd that can be cut: the link is lost, robotd keeps running. Each chunk
    robotd sends (a reply) is passed on `reply_delay_s` late, as over a slow link."""

    def __init__(self, port: int, reply_delay_s: float = 0.0) -> None:
        self.target, self.sockets, self.reply_delay_s = port, [], reply_delay_s
        self.server = socket.create_server(("127.0.0.1", 0))
        self.url = f"socket://127.0.0.1:{self.server.getsockname()[1]}"
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                host, _ = self.server.accept()
            except OSError:
                return
            robot = socket.create_connection(("127.0.0.1", self.target))
            self.sockets += [host, robot]
            for a, b, delay in ((host, robot, 0.0), (robot, host, self.reply_delay_s)):
                threading.Thread(target=self._pipe, args=(a, b, delay), daemon=True).start()

    @staticmethod
    def _pipe(source: socket.socket, sink: socket.socket, delay_s: float) -> None:
        try:
            while data := source.recv(65536):
                time.sleep(delay_s)
                sink.sendall(data)
        except OSError:
            pass

    def cut(self) -> None:
        self.server.close()
        for s in self.sockets:
            s.shutdown(socket.SHUT_RDWR)
            s.close()


# --- the virtual lab -----------------------------------------------------------------------------------------


def alive(pid: int) -> bool:
    """Whether process `pid` runs (a zombie, exited but not yet reaped, does not)."""
    try:
        status = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return status != "Z"


def start_lab(folder: Path, gap: str = "none", *options: str) -> subprocess.Popen:
    """`robotctl lab --gap GAP [OPTIONS]` in `folder` (camera on any free port), once it says it is ready."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    lab = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "robotctl.host",
            "lab",
            "--dir",
            str(folder),
            "--gap",
            gap,
            "--camera-port",
            "0",
            *options,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    first = lab.stdout.readline()
    while first and not first.startswith("lab ready"):
        first = lab.stdout.readline()
    assert first.startswith("lab ready"), f"the lab did not start: {lab.stdout.read()}"
    return lab


def kill_lab(lab: subprocess.Popen, folder: Path) -> None:
    """After a failed test: the lab and the robotd it left, killed."""
    if lab.poll() is None:
        lab.kill()
        lab.wait()
    if (folder / "lab.json").exists():
        robotd = json.loads((folder / "lab.json").read_text())["robots"]["spider9"]["robotd_pid"]
        if alive(robotd):
            os.kill(robotd, 9)
