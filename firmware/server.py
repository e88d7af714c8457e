"""The link servers: the protocol over TCP (loopback) and over a serial line, one robot behind them."""

from __future__ import annotations

import hashlib
import hmac
import logging
import secrets
import socket
import socketserver
import threading
import time
from collections.abc import Callable

from ..core.protocol import IDLE_S, REPLY, REQUEST, BadFrame, Decoder, encode
from .robot import Robot

log = logging.getLogger("robotd")


class Session:
    """One connection's authentication: with a token, nothing but `challenge` and `auth` is answered until
    the host proves it holds the token: auth.hmac = HMAC-SHA256(token, challenge nonce), hex."""

    def __init__(self, token: bytes | None, peer: str) -> None:
        self.token, self.peer = token, peer
        self.authenticated = token is None
        self.nonce: bytes | None = None

    def handle(self, robot: Robot, message: dict) -> dict:
        command, reply = message.get("cmd"), {"id": message.get("id")}
        if command == "challenge":
            self.nonce = secrets.token_bytes(32)
            return {**reply, "ok": True, "nonce": self.nonce.hex()}
        if command == "auth":
            expected = hmac.new(self.token or b"", self.nonce or b"", hashlib.sha256).hexdigest() if self.nonce else None
            given = message.get("hmac")
            self.nonce = None  # one try per challenge
            if expected is None or not isinstance(given, str) or not hmac.compare_digest(expected, given):
                log.warning("%s: authentication refused (wrong token or no challenge)", self.peer)
                return {**reply, "ok": False, "error": "authentication refused"}
            self.authenticated = True
            return {**reply, "ok": True}
        if not self.authenticated:
            return {**reply, "ok": False, "error": "authentication required: send challenge, then auth"}
        return robot.handle(message)


def serve_stream(robot: Robot, read: Callable[[], bytes], write: Callable[[bytes], None], closed: threading.Event, peer: str,
                 token: bytes | None = None) -> None:
    """Answer requests from one byte stream until it closes; `read` returns b"" after IDLE_S of silence."""
    decoder = Decoder()
    session = Session(token, peer)
    dropped, logged_at = 0, 0.0
    while not closed.is_set():
        data = read()
        items = list(decoder.feed(data)) if data else decoder.expire()
        for item in items:
            if isinstance(item, BadFrame):
                dropped += 1
                if time.monotonic() - logged_at >= 1.0:  # a flood of garbage must not flood the log
                    log.warning("%s: dropped %d bad frame(s), the last: %s", peer, dropped, item.reason)
                    dropped, logged_at = 0, time.monotonic()
                reply = {"id": None, "ok": False, "error": f"bad frame: {item.reason}"}
            elif item.kind != REQUEST:
                reply = {"id": item.message.get("id"), "ok": False, "error": "expected a request frame"}
            else:
                reply = session.handle(robot, item.message)
            write(encode(REPLY, reply))


def tcp_server(robot: Robot, host: str, port: int, token: bytes | None = None) -> socketserver.ThreadingTCPServer:
    """One session per connection; with a token, each must pass the HMAC challenge-response first (the
    configuration refuses TCP off loopback without one)."""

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

            peer = f"tcp {self.client_address[0]}:{self.client_address[1]}"
            try:
                serve_stream(robot, read, self.request.sendall, closed, peer, token)
            except OSError as exc:  # the client hung up or the network went away: nothing to answer any more
                log.info("%s: connection lost (%s)", peer, exc.strerror or type(exc).__name__)

    socketserver.ThreadingTCPServer.allow_reuse_address = True
    server = socketserver.ThreadingTCPServer((host, port), Handler)
    server.daemon_threads = True
    return server


def serial_link(robot: Robot, device: str, baud: int, closed: threading.Event) -> threading.Thread:
    import serial

    line = serial.serial_for_url(device, baudrate=baud, timeout=IDLE_S)
    # Read what has arrived, or wait (up to IDLE_S) for one byte: a request is answered when it is whole, not
    # when the read's timeout runs out.
    read = lambda: line.read(max(1, line.in_waiting))  # noqa: E731
    thread = threading.Thread(target=serve_stream, args=(robot, read, line.write, closed, device), daemon=True)
    thread.start()
    return thread
