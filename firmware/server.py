"""The link servers: the protocol over TCP (loopback) and over a serial line, one robot behind them."""

from __future__ import annotations

import ipaddress
import logging
import socket
import socketserver
import threading
from collections.abc import Callable

from .protocol import REPLY, REQUEST, BadFrame, Decoder, encode
from .robot import Robot

log = logging.getLogger("robotd")
IDLE_S = 0.5  # a partial frame pending this long on a quiet line is given up


def serve_stream(robot: Robot, read: Callable[[], bytes], write: Callable[[bytes], None], closed: threading.Event, peer: str) -> None:
    """Answer requests from one byte stream until it closes; `read` returns b"" after IDLE_S of silence."""
    decoder = Decoder()
    while not closed.is_set():
        data = read()
        items = list(decoder.feed(data)) if data else decoder.expire()
        for item in items:
            if isinstance(item, BadFrame):
                log.warning("%s: dropped a frame: %s", peer, item.reason)
                reply = {"id": None, "ok": False, "error": f"bad frame: {item.reason}"}
            elif item.kind != REQUEST:
                reply = {"id": item.message.get("id"), "ok": False, "error": "expected a request frame"}
            else:
                reply = robot.handle(item.message)
            write(encode(REPLY, reply))


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
    except (OSError, ValueError):
        return False


def tcp_server(robot: Robot, host: str, port: int) -> socketserver.ThreadingTCPServer:
    if not is_loopback(host):
        raise ValueError(f"link.tcp_interface {host!r} is not loopback: token authentication is not implemented yet, so "
                         "robotd only listens on 127.0.0.1 (use the serial link or an SSH tunnel)")

    class Handler(socketserver.BaseRequestHandler):
        def handle(self) -> None:
            self.request.settimeout(IDLE_S)
            closed = threading.Event()

            def read() -> bytes:
                try:
                    data = self.request.recv(65536)
                except socket.timeout:
                    return b""
                if not data:
                    closed.set()
                return data

            serve_stream(robot, read, self.request.sendall, closed, f"tcp {self.client_address[0]}")

    socketserver.ThreadingTCPServer.allow_reuse_address = True
    server = socketserver.ThreadingTCPServer((host, port), Handler)
    server.daemon_threads = True
    return server


def serial_link(robot: Robot, device: str, baud: int, closed: threading.Event) -> threading.Thread:
    import serial

    line = serial.serial_for_url(device, baudrate=baud, timeout=IDLE_S)
    thread = threading.Thread(target=serve_stream, args=(robot, lambda: line.read(4096), line.write, closed, device), daemon=True)
    thread.start()
    return thread
