"""The lab's arena (`LabWorld`) in a process of its own, so its physics keeps the wall clock while the lab's
own process renders the camera: in one process, the rendering threads held the interpreter lock the physics
thread waited for, and on a busy host a thread that holds it is often off the cpu.

The arena process asks the scheduler for a higher priority (`host.priority`), as the lab does for its robotd
processes; what it got is in `priority`. The lab's process asks it
for scenes (the camera), its status and for robots put back, over one pipe.
"""

from __future__ import annotations

import logging
import multiprocessing
import signal
import threading
from collections.abc import Sequence

from ..priority import raise_priority
from .world import LabWorld, RobotSpec

log = logging.getLogger("robotctl.lab")


class ArenaProcess:
    """`LabWorld`'s interface, served by a child process: `start()` starts it (the servo sockets' ports),
    `stop()` ends it."""

    def __init__(self, robots: Sequence[RobotSpec], stand: bool = False) -> None:
        context = multiprocessing.get_context("spawn")  # no fork of a process with threads
        self._pipe, child = context.Pipe()
        self._process = context.Process(target=_serve, args=(child, list(robots), stand), name="lab-arena", daemon=True)
        self._lock = threading.Lock()  # one request and its reply at a time (the camera's and the status's threads)
        self.priority: dict = {}

    def start(self) -> dict[str, int]:
        self._process.start()
        self.priority, ports = self._ask("start")
        return ports

    def _ask(self, what: str, *args):
        with self._lock:
            self._pipe.send((what, args))
            reply = self._pipe.recv()
        if isinstance(reply, BaseException):
            raise reply
        return reply

    @property
    def pid(self) -> int | None:
        return self._process.pid

    def scene(self, marker_ids: dict[str, int]):
        return self._ask("scene", marker_ids)

    def status(self) -> dict:
        return self._ask("status")

    def put_back(self, name: str) -> None:
        self._ask("put_back", name)

    def stop(self) -> None:
        if self._process.is_alive():
            try:
                self._ask("stop")
            except (EOFError, OSError):
                pass  # it ended meanwhile
        self._process.join(timeout=10)
        if self._process.is_alive():
            self._process.kill()
            self._process.join()


def _serve(pipe, robots: list[RobotSpec], stand: bool) -> None:
    """The arena process: builds and starts the arena, answers requests until `stop` or the lab's end. A Ctrl-C
    in the lab's terminal is the lab's to handle: it stops the robotd processes first, on the running arena."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    priority = raise_priority()
    world = LabWorld(robots, stand=stand)
    handlers = {"scene": world.scene, "status": world.status, "put_back": world.put_back}
    try:
        pipe.recv()  # start
        pipe.send((priority, world.start()))
        while True:
            what, args = pipe.recv()
            if what == "stop":
                break
            try:
                reply = handlers[what](*args)
            except Exception as exc:  # the lab's process raises it where it asked
                reply = exc
            pipe.send(reply)
    except EOFError:
        log.warning("the lab's process went away; the arena stops")
        return
    finally:
        world.stop()
    pipe.send(None)
