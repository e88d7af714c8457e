"""`robotd --config FILE`: the robot's daemon. Serves the link, runs trials, fails safe on SIGTERM/SIGINT."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

from ..core.errors import RobotctlError
from .config import load_config
from .robot import Robot
from .server import serial_link, tcp_server

log = logging.getLogger("robotd")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="robotd", description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="/etc/robotd.toml")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s robotd %(levelname)s %(message)s")
    try:
        config = load_config(args.config)
        robot = Robot(config)
        server = (
            tcp_server(robot, config.link.tcp_interface, config.link.tcp_port, config.link.token_file)
            if config.link.tcp_port is not None else None
        )
        closed = threading.Event()
        if config.link.serial:
            serial_link(robot, config.link.serial, config.link.baud, closed)
    except (RobotctlError, OSError) as exc:  # a bad file or a missing device; pyserial's SerialException is an OSError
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
