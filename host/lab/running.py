"""The labs that run on this machine, found by their folder or by a port they hold; and stopping or resetting one.

A lab announces itself in the machine's list of labs (`labs_dir()/PID.json`: its folder, the ports it holds and
its robotd processes) from the moment it has bound its first port, and withdraws when it ends. So a lab that is
still starting can be stopped, and a port another lab holds is reported as that lab. Its folder's `lab.json`,
with the same facts, is written only once the lab is ready: that file is what a script waits for.
"""

from __future__ import annotations

import json
import os
import signal
import tempfile
import time
from pathlib import Path

from ...core.errors import RobotctlError
from ...core.files import write_atomic

STATE = "lab.json"  # in the lab's folder, once the lab is ready
STOP_S = 30.0  # for a robotd to ramp its servos to neutral, relax them and exit on SIGTERM


class LabError(RobotctlError, RuntimeError):
    """The lab cannot start, or cannot be stopped, for a reason a person can act on."""


def labs_dir() -> Path:
    """The machine's list of running labs: in the user's runtime folder (XDG_RUNTIME_DIR), else the temporary one."""
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    return Path(base) / f"robotctl-labs-{os.getuid()}"


def alive(pid: int, needle: str | None = None) -> bool:
    """Whether process `pid` runs (and its command line contains `needle`: a pid may have been reused)."""
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        status = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return status != "Z" and (needle is None or needle in cmdline)


def write_json(path: Path, data: dict) -> None:
    """A lab's JSON file (its entry in the list, lab.json, status.json, .truth.json): indented, written atomically,
    so that a reader never sees half of one."""
    write_atomic(path, (json.dumps(data, indent=2) + "\n").encode())


def announce(state: dict) -> None:
    """Put (or update) this lab in the machine's list: `state` has its pid, folder, ports and robotd pids."""
    folder = labs_dir()
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    write_json(folder / f"{state['pid']}.json", state)


def withdraw(pid: int) -> None:
    (labs_dir() / f"{pid}.json").unlink(missing_ok=True)


def _runs(state: dict) -> bool:
    """Whether the lab's own process runs (not only robotd processes it left behind)."""
    return alive(int(state["pid"]), "robotctl")


def _robotd_alive(state: dict) -> list[tuple[str, int]]:
    return [
        (name, int(robot["robotd_pid"]))
        for name, robot in state.get("robots", {}).items()
        if robot.get("robotd_pid") and alive(int(robot["robotd_pid"]), "robotctl.firmware.daemon")
    ]


def labs() -> list[dict]:
    """Every lab in the machine's list whose process runs, or which left robotd processes behind (it was
    killed); entries of neither kind are removed."""
    found = []
    for path in sorted(labs_dir().glob("*.json")):
        try:
            state = json.loads(path.read_text())
        except (OSError, ValueError):
            continue  # being written, or not ours
        if _runs(state) or _robotd_alive(state):
            found.append(state)
        else:
            path.unlink(missing_ok=True)
    return found


def lab_in(folder: Path) -> dict | None:
    """The lab whose folder is `folder` (running, starting, or killed with its robotd processes left), or None."""
    folder = folder.resolve()
    listed = [s for s in labs() if Path(s["folder"]) == folder]
    if listed:
        return listed[0]
    try:  # a lab listed elsewhere (another user's runtime folder, say) still has its folder's lab.json
        state = json.loads((folder / STATE).read_text())
    except (OSError, ValueError):
        return None
    return state if _runs(state) or _robotd_alive(state) else None


def running_lab(folder: Path) -> dict | None:
    """The lab whose process runs in `folder`, or None."""
    state = lab_in(folder)
    return state if state is not None and _runs(state) else None


def _running_labs() -> list[dict]:
    return [s for s in labs() if _runs(s)]


def holder(port: int) -> dict | None:
    """The running lab that holds `port` (its camera's, its board's, a robot's link or servo socket), or None."""
    return next((s for s in _running_labs() if port in s.get("ports", {}).values()), None)


def lab_of_robot(link_url: str) -> dict | None:
    """The running lab whose robot answers at `link_url` (socket://127.0.0.1:PORT), or None: a real robot."""
    prefix = "socket://127.0.0.1:"
    if not link_url.startswith(prefix) or not link_url[len(prefix) :].isdigit():
        return None
    port = int(link_url[len(prefix) :])
    return next(
        (s for s in _running_labs() if any(r.get("link_port") == port for r in s.get("robots", {}).values())), None
    )


def default_folder() -> Path:
    """Where the lab commands look without --dir: the current folder if a lab runs there (its start message says
    to run robotctl from there), else ./lab."""
    here = Path.cwd()
    return here if lab_in(here) is not None else Path("lab")


def _none_there(folder: Path) -> LabError:
    """ "No lab runs there", with the labs that do run, so a wrong --dir is seen at once."""
    others = [f"{s['folder']} (pid {s['pid']})" for s in _running_labs()]
    where = f"; labs running: {', '.join(others)}" if others else f"; start one with robotctl lab --dir {folder}"
    return LabError(f"{folder.resolve()}: no lab runs there{where}")


def reset_lab(folder: Path) -> str:
    """Ask the lab running in `folder` to carry its robots back to their start places (SIGUSR1: `Lab.serve`
    does it within its status period); what was asked, as a line."""
    state = running_lab(folder)
    if state is None:
        raise _none_there(folder)
    os.kill(int(state["pid"]), signal.SIGUSR1)
    return f"lab (pid {state['pid']}): {', '.join(state['robots'])} carried back to the start"


def stop_lab(folder: Path, timeout_s: float = STOP_S + 30.0) -> list[str]:
    """End the lab running (or starting) in `folder`: SIGTERM to its process, which stops its robotd processes
    and the arena; once it has gone, any robotd it left (it was killed) is stopped too. What was stopped, as lines."""
    state = lab_in(folder)
    if state is None:
        raise _none_there(folder)
    done = []
    pid = int(state["pid"])
    if _runs(state):
        if not _terminated(pid, timeout_s):
            raise LabError(f"the lab (pid {pid}) did not stop within {timeout_s:g} s")
        done.append(f"lab (pid {pid}) stopped")
    for name, robotd in _robotd_alive(state):  # the lab died without stopping them
        if not _terminated(robotd, STOP_S):
            os.kill(robotd, signal.SIGKILL)
        done.append(f"robotd of {name} (pid {robotd}) stopped")
    (Path(state["folder"]) / STATE).unlink(missing_ok=True)
    withdraw(pid)
    return done


def _terminated(pid: int, timeout_s: float) -> bool:
    """SIGTERM to `pid`; whether it has gone within `timeout_s`."""
    os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    while alive(pid) and time.monotonic() < deadline:
        time.sleep(0.1)
    return not alive(pid)
