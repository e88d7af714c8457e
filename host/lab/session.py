"""A running virtual lab: its folder, the arena (`LabWorld`, in this process) and one real robotd process per
robot, with the `lab` servo backend; and `stop_lab`, which ends the lab running in a folder.

The folder holds what the robot tools need, so they work verbatim from it as the current directory:
`robots.toml` (robots named after their bodies), `NAME.token`, and per robot `NAME/robotd.toml`, its state
(`NAME/state/`) and log (`NAME/robotd.log`). Also `lab.json` (this process and each robotd: pids, ports; while
the lab runs), `status.json` (each robot's core pose, hinge angles and servo state, every second) and
`.truth.json` (the hidden servo truth: for tests and the reality-gap measurement, not shown by robotctl).
"""

from __future__ import annotations

import json
import os
import re
import secrets
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ...core.body import Body
from ...core.errors import RobotctlError
from ...core.files import write_atomic
from ...core.pulses import ServoMapping
from ..registry import FILENAME
from .world import LabWorld, RobotSpec, hidden_truth

STATE, STATUS, TRUTH = "lab.json", "status.json", ".truth.json"
MAPPING = ServoMapping(neutral_us=1500.0, min_us=800.0, max_us=2200.0, degrees_per_us=0.096)  # every lab servo's [servo]
READY_S = 90.0  # for a robotd to say "robotd ready" (a loaded machine imports numpy slowly)
STOP_S = 30.0  # for a robotd to ramp its servos to neutral, relax them and exit on SIGTERM
LISTENING = re.compile(r"listening on 127\.0\.0\.1:(\d+)")


class LabError(RobotctlError, RuntimeError):
    """The lab cannot start, or cannot be stopped, for a reason a person can act on."""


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

    def __init__(self, folder: Path, bodies: list[tuple[Body, str]], gap: str = "default", seed: int = 0) -> None:
        """`bodies`: each body with what robotd.toml and robots.toml call it (a suite name or an absolute YAML path)."""
        self.folder = folder.resolve()
        self.gap, self.seed = gap, seed
        self.names = robot_names([b for b, _ in bodies])
        self.body_specs = dict(zip(self.names, (spec for _, spec in bodies)))
        specs = []
        for i, (name, (body, _)) in enumerate(zip(self.names, bodies)):
            count = len(body.hinges)
            truth = hidden_truth(count, gap, np.random.default_rng([seed, i]))
            specs.append(RobotSpec(name, body, (MAPPING,) * count, truth))
        self.specs = {s.name: s for s in specs}
        self.world: LabWorld | None = None
        self.processes: dict[str, subprocess.Popen] = {}
        self.ports: dict[str, int] = {}
        self.servo_ports: dict[str, int] = {}

    def start(self) -> None:
        running = running_lab(self.folder)
        if running is not None:
            raise LabError(f"{self.folder}: a lab is already running there (pid {running['pid']}); "
                           f"stop it first: robotctl lab stop --dir {self.folder}")
        self.folder.mkdir(parents=True, exist_ok=True)
        self.world = LabWorld(list(self.specs.values()))
        self.servo_ports = self.world.start()
        self._write(TRUTH, {"gap": self.gap, "seed": self.seed, "robots": {
            name: {h.id: asdict(t) for h, t in zip(spec.body.hinges, spec.truth)} for name, spec in self.specs.items()}})
        for name in self.names:
            self.processes[name] = self._start_robotd(name)
        self._write_state()  # the pids, before waiting: `lab stop` finds them even if this process dies now
        for name in self.names:
            self.ports[name] = self._wait_ready(name)
        self._write_registry()
        self._write_state()
        self.write_status()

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
            return subprocess.Popen([sys.executable, "-m", "robotctl.firmware.daemon", "--config", str(config)],
                                    stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)

    def _robotd_toml(self, name: str, token: Path) -> str:
        count = len(self.specs[name].body.hinges)
        return f"""# robotd of the virtual robot {name}, written by `robotctl lab`: its servos are the lab arena's.
name = "{name}"
body = {json.dumps(self.body_specs[name])}
state_dir = {json.dumps(str(self.folder / name / "state"))}

[driver]
type = "lab"
channels = {list(range(count))}
address = "127.0.0.1:{self.servo_ports[name]}"
robot = "{name}"

[servo]
neutral_us = {MAPPING.neutral_us}
min_us = {MAPPING.min_us}
max_us = {MAPPING.max_us}
degrees_per_us = {MAPPING.degrees_per_us}

[status]
pin_factory = "mock"

[link]
tcp_port = 0                     # robotd takes a free port; robots.toml gets the one it listens on
tcp_interface = "127.0.0.1"
token_file = {json.dumps(str(token))}

[realtime]                       # a lab machine shares its cpus: no SCHED_FIFO, no locked memory
priority = 0
lock_memory = false
"""

    def _wait_ready(self, name: str) -> int:
        """The robotd's TCP port, once it has said "robotd ready"; its log's tail if it exits or takes too long."""
        log, process = self.folder / name / "robotd.log", self.processes[name]
        deadline = time.monotonic() + READY_S
        while time.monotonic() < deadline:
            text = log.read_text()
            port = LISTENING.search(text)
            if "robotd ready" in text and port:
                return int(port.group(1))
            if process.poll() is not None:
                raise LabError(f"robotd of {name} exited with status {process.returncode} before it was ready; "
                               f"{log}:\n{_tail(text)}")
            time.sleep(0.1)
        raise LabError(f"robotd of {name} did not get ready in {READY_S:g} s; {log}:\n{_tail(log.read_text())}")

    def _write_registry(self) -> None:
        lines = ["# The virtual lab's robots, written by `robotctl lab`: run robotctl from this folder.",
                 f'default = "{self.names[0]}"', ""]
        for name in self.names:
            lines += [f"[robots.{name}]", f"body = {json.dumps(self.body_specs[name])}",
                      f'link = "socket://127.0.0.1:{self.ports[name]}"', f'token_file = "{name}.token"', ""]
        write_atomic(self.folder / FILENAME, "\n".join(lines).encode())

    def _write_state(self) -> None:
        self._write(STATE, {"pid": os.getpid(), "gap": self.gap, "seed": self.seed, "robots": {
            name: {"body": self.body_specs[name], "robotd_pid": p.pid, "link_port": self.ports.get(name),
                   "servo_port": self.servo_ports[name]} for name, p in self.processes.items()}})

    def write_status(self) -> None:
        """status.json: what the lab shows of its robots now, and whether each robotd runs."""
        status = self.world.status()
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
        if self.world is None:  # never started (another lab runs in the folder, or the arena failed): nothing to end
            return
        for process in self.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        for process in self.processes.values():
            try:
                process.wait(timeout=STOP_S)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
        self.write_status()
        self.world.stop()
        (self.folder / STATE).unlink(missing_ok=True)

    def serve(self, stop: threading.Event) -> None:
        """Until `stop`: status.json every second, and one line for a robotd that exits on its own."""
        reported: set[str] = set()
        while not stop.wait(1.0):
            self.write_status()
            for name, code in self.exited().items():
                if name not in reported:
                    reported.add(name)
                    print(f"robotd of {name} exited with status {code}; see {self.folder / name / 'robotd.log'}",
                          file=sys.stderr, flush=True)


def _tail(text: str, lines: int = 10) -> str:
    return "\n".join(text.splitlines()[-lines:])


def _alive(pid: int, needle: str | None = None) -> bool:
    """Whether process `pid` runs (and its command line contains `needle`: a pid may have been reused)."""
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        status = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return status != "Z" and (needle is None or needle in cmdline)


def running_lab(folder: Path) -> dict | None:
    """The state of the lab that runs in `folder`, or None (no lab.json, or its process is gone)."""
    try:
        state = json.loads((folder / STATE).read_text())
    except (OSError, ValueError):
        return None
    return state if _alive(int(state["pid"]), "robotctl") else None


def stop_lab(folder: Path, timeout_s: float = STOP_S + 30.0) -> list[str]:
    """End the lab running in `folder`: SIGTERM to its process, which stops its robotd processes and the
    arena; once it has gone, any robotd it left (it was killed) is stopped too. What was stopped, as lines."""
    path = folder / STATE
    try:
        state = json.loads(path.read_text())
    except OSError:
        raise LabError(f"{folder}: no lab runs there (no {STATE}); start one with robotctl lab --dir {folder}") from None
    except ValueError as exc:
        raise LabError(f"{path}: not a lab state file ({exc})") from None
    done = []
    pid = int(state["pid"])
    if _alive(pid, "robotctl"):
        os.kill(pid, signal.SIGTERM)
        deadline = time.monotonic() + timeout_s
        while _alive(pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        if _alive(pid):
            raise LabError(f"the lab (pid {pid}) did not stop within {timeout_s:g} s")
        done.append(f"lab (pid {pid}) stopped")
    for name, robot in state["robots"].items():
        robotd = int(robot["robotd_pid"])
        if _alive(robotd, "robotctl.firmware.daemon"):  # the lab died without stopping it
            os.kill(robotd, signal.SIGTERM)
            deadline = time.monotonic() + STOP_S
            while _alive(robotd) and time.monotonic() < deadline:
                time.sleep(0.1)
            if _alive(robotd):
                os.kill(robotd, signal.SIGKILL)
            done.append(f"robotd of {name} (pid {robotd}) stopped")
    path.unlink(missing_ok=True)
    return done
