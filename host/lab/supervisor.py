"""The lab's robotd processes, one real robotd per robot: started, known ready, stopped.

Each runs in a process session of its own, so that a Ctrl-C in the lab's terminal reaches only the lab, which then
stops them in order; at the arena's raised priority where that is permitted (`raise_priority`). A robotd is ready
once it has written its ready file (`--ready-file`: robotd's own word that it serves its link, not a line of its
log). It is stopped with SIGTERM (its servos ramp to neutral, then relax) and killed if it takes longer than STOP_S.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from ..priority import raise_priority
from .running import STOP_S, LabError

READY_S = 90.0  # for a robotd to get ready (a loaded machine imports numpy slowly)
READY = "robotd.ready.json"  # in each robot's folder: robotd writes it once it serves its link (`--ready-file`)
LOG = "robotd.log"  # in each robot's folder: robotd's output


class Supervisor:
    """The robotd processes by robot name, with each one's link port once it is ready and its scheduling
    priority."""

    def __init__(self) -> None:
        self.processes: dict[str, subprocess.Popen] = {}
        self.ports: dict[str, int] = {}  # each ready robotd's TCP link port, from its ready file
        self.priorities: dict[str, dict] = {}  # what `raise_priority` got for each robotd
        self._homes: dict[str, Path] = {}

    def start(self, name: str, home: Path, config: Path) -> None:
        """robotd of robot `name` on `config`, its log and ready file in `home` (a ready file left from before is
        removed first)."""
        with (home / LOG).open("w") as log:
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
        self.processes[name], self._homes[name] = process, home

    def log(self, name: str) -> Path:
        return self._homes[name] / LOG

    def wait_ready(self, name: str) -> None:
        """The robotd's TCP port into `ports`, once it has written its ready file; its log's tail if it exits or
        takes longer than READY_S."""
        ready, log, process = self._homes[name] / READY, self.log(name), self.processes[name]
        deadline = time.monotonic() + READY_S
        while time.monotonic() < deadline:
            if ready.exists():
                self.ports[name] = int(json.loads(ready.read_text())["tcp_port"])
                return
            if process.poll() is not None:
                raise LabError(
                    f"robotd of {name} exited with status {process.returncode} before it was ready; "
                    f"{log}:\n{_tail(log.read_text())}"
                )
            time.sleep(0.1)
        raise LabError(f"robotd of {name} did not get ready in {READY_S:g} s; {log}:\n{_tail(log.read_text())}")

    def running(self, name: str) -> bool:
        process = self.processes.get(name)
        return process is not None and process.poll() is None

    def exited(self) -> dict[str, int]:
        """The robotd processes that have exited on their own, with their status."""
        return {name: p.returncode for name, p in self.processes.items() if p.poll() is not None}

    def stop(self) -> None:
        """Every robotd stopped: SIGTERM to all at once, then each waited for (killed after STOP_S)."""
        for process in self.processes.values():
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        for process in self.processes.values():
            try:
                process.wait(timeout=STOP_S)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def _tail(text: str, lines: int = 10) -> str:
    return "\n".join(text.splitlines()[-lines:])
