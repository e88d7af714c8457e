"""`robotd --config FILE`: the robot's daemon. Serves the link, runs trials, fails safe on SIGTERM/SIGINT.

Real time (`realtime`): applied once the configuration is read, before any other thread starts (so the
link threads inherit the cpus off the trial's); what was not permitted is logged once the links are open and
`hello` reports it (`robot.realtime`)."""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

from ..core.errors import ConfigError, RobotctlError
from ..core.files import write_atomic
from . import realtime
from .config import RobotConfig, load_config
from .robot import Robot
from .server import serial_link, tcp_server

log = logging.getLogger("robotd")
DEFAULT_CONFIG = "/etc/robotd.toml"


@contextlib.contextmanager
def _naming(key: str, what: str) -> Iterator[None]:
    """A link that cannot be opened (a port in use, no such serial device) is a config error naming its key."""
    try:
        yield
    except OSError as exc:  # pyserial's SerialException is an OSError
        raise ConfigError(f"{key}: cannot open {what}: {exc.strerror or exc}") from None


def make_robot(config: RobotConfig) -> Robot:
    """The robot of `config`, with real time applied as `[realtime]` asks and the report on `robot.realtime`."""
    report = realtime.apply(config.realtime, log_now=False)
    robot = Robot(config)
    robot.realtime = report
    return robot


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="robotd", description=__doc__.splitlines()[0])
    parser.add_argument(
        "--config", default=DEFAULT_CONFIG, help=f"the robot's configuration (default: {DEFAULT_CONFIG})"
    )
    parser.add_argument(
        "--ready-file", type=Path, help="write this JSON file once ready: pid, robot, tcp port (for a supervisor)"
    )
    args = parser.parse_args(argv)
    if not Path(args.config).exists():
        print(
            f"robotd: {args.config}: no such file; give the robot's configuration with --config FILE "
            f"(docs/robot.md; an example: examples/robotd-spider9.toml)",
            file=sys.stderr,
        )
        return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s robotd %(levelname)s %(message)s")
    try:
        config = load_config(args.config)
        robot = make_robot(config)
        link, server, closed, failures = config.link, None, threading.Event(), []

        def lost(reason: str) -> None:  # a link that fails ends robotd with an error: its supervisor restarts it
            log.error("%s; stopping", reason)
            failures.append(reason)
            closed.set()

        if link.tcp_port is not None:
            with _naming(f"{config.source}: field 'link.tcp_port'", f"{link.tcp_interface}:{link.tcp_port}"):
                server = tcp_server(robot, link.tcp_interface, link.tcp_port, config.link_token())
        if link.serial:
            with _naming(f"{config.source}: field 'link.serial'", link.serial):
                serial_link(robot, link.serial, link.baud, closed, lost)
    except (RobotctlError, OSError) as exc:  # a bad file or a missing device
        print(f"robotd: {exc}", file=sys.stderr)
        return 2

    def terminate(signum, frame) -> None:
        closed.set()

    signal.signal(signal.SIGTERM, terminate)
    signal.signal(signal.SIGINT, terminate)
    if server is not None:
        threading.Thread(target=server.serve_forever, daemon=True).start()
        log.info("listening on %s:%d", *server.server_address)
    if config.link.serial:
        log.info("serving %s at %d baud", config.link.serial, config.link.baud)
    realtime.announce(robot.realtime)
    print(f"robotd ready: {config.name} ({config.body.name})", flush=True)
    if args.ready_file is not None:
        ready = {"pid": os.getpid(), "robot": config.name, "tcp_port": server.server_address[1] if server else None}
        write_atomic(args.ready_file, json.dumps(ready).encode())
    closed.wait()
    log.info("stopping: servos to neutral, then relaxed")
    robot.shutdown()
    if server is not None:
        server.shutdown()
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
