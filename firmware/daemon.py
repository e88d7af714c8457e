"""`robotd --config FILE`: the robot's daemon. Serves the link, runs trials, fails safe on SIGTERM/SIGINT."""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
import threading
from collections.abc import Iterator

from ..core.errors import ConfigError, RobotctlError
from .config import load_config
from .robot import Robot
from .server import serial_link, tcp_server

log = logging.getLogger("robotd")


@contextlib.contextmanager
def _naming(key: str, what: str) -> Iterator[None]:
    """A link that cannot be opened (a port in use, no such serial device) is a config error naming its key."""
    try:
        yield
    except OSError as exc:  # pyserial's SerialException is an OSError
        raise ConfigError(f"{key}: cannot open {what}: {exc.strerror or exc}") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="robotd", description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="/etc/robotd.toml")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s robotd %(levelname)s %(message)s")
    try:
        config = load_config(args.config)
        robot = Robot(config)
        link, server, closed = config.link, None, threading.Event()
        if link.tcp_port is not None:
            with _naming(f"{config.source}.link.tcp_port", f"{link.tcp_interface}:{link.tcp_port}"):
                server = tcp_server(robot, link.tcp_interface, link.tcp_port, config.link_token())
        if link.serial:
            with _naming(f"{config.source}.link.serial", link.serial):
                serial_link(robot, link.serial, link.baud, closed)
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
    print(f"robotd ready: {config.name} ({config.body.name})", flush=True)
    closed.wait()
    log.info("stopping: servos to neutral, then relaxed")
    robot.shutdown()
    if server is not None:
        server.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
