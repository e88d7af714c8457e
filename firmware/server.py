"""The link servers: the protocol over TCP (loopback) and over a serial line, one robot behind them."""

from __future__ import annotations

import hashlib
import hmac
import logging
import secrets
import socketserver
import threading
import time
from collections.abc import Callable

from ..core.contract import Auth, Challenge, Nonce
from ..core.errors import CommandError
from ..core.protocol import (
    IDLE_S,
    REPLY,
    REQUEST,
    BadFrame,
    Decoder,
    Frame,
    TcpServer,
    encode,
)
from ..core.schema import dump, shown
from .requests import parse, reply_id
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
        reply = {"id": reply_id(message)}
        try:
            request = parse(message)
            if isinstance(request, (Challenge, Auth)):
                return {**reply, **self._authenticate(request)}
        except CommandError as exc:
            return {**reply, "ok": False, "error": str(exc)}
        if not self.authenticated:
            return {**reply, "ok": False, "error": "authentication required: send challenge, then auth"}
        return robot.handle(message)

    def _authenticate(self, request: Challenge | Auth) -> dict:
        if isinstance(request, Challenge):
            self.nonce = secrets.token_bytes(32)
            return {"ok": True, **dump(Nonce(self.nonce.hex()))}
        expected = hmac.new(self.token or b"", self.nonce, hashlib.sha256).hexdigest() if self.nonce else None
        self.nonce = None  # one try per challenge
        if expected is None or not hmac.compare_digest(expected, request.hmac):
            log.warning("%s: authentication refused (wrong token or no challenge)", self.peer)
            return {"ok": False, "error": "authentication refused"}
        self.authenticated = True
        return {"ok": True}


def serve_stream(
    robot: Robot,
    read: Callable[[], bytes],
    write: Callable[[bytes], None],
    closed: threading.Event,
    peer: str,
    token: bytes | None = None,
) -> None:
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
            write(_answer(item, session, robot, peer))


def _answer(item: Frame | BadFrame, session: Session, robot: Robot, peer: str) -> bytes:
    """The reply frame to one decoded frame, whatever happens: a request that trips a bug in robotd (or a
    reply that cannot be framed) gets an error reply, its traceback goes to the log, and the link keeps serving."""
    message = item.message if isinstance(item, Frame) else {}
    try:
        if isinstance(item, BadFrame):
            reply = {"id": None, "ok": False, "error": f"bad frame: {item.reason}"}
        elif item.kind != REQUEST:
            reply = {"id": reply_id(message), "ok": False, "error": "expected a request frame"}
        else:
            reply = session.handle(robot, message)
        return encode(REPLY, reply)
    except Exception as exc:
        log.exception("%s: internal error answering %s", peer, shown(message.get("cmd")))
        return encode(
            REPLY,
            {
                "id": reply_id(message),
                "ok": False,
                "error": f"internal error in robotd ({type(exc).__name__}); see its log",
            },
        )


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
                except TimeoutError:
                    return b""
                if not data:
                    closed.set()
                return data

            peer = f"tcp {self.client_address[0]}:{self.client_address[1]}"
            try:
                serve_stream(robot, read, self.request.sendall, closed, peer, token)
            except OSError as exc:  # the client hung up or the network went away: nothing to answer any more
                log.info("%s: connection lost (%s)", peer, exc.strerror or type(exc).__name__)

    server = TcpServer((host, port), Handler)
    return server


def serial_link(
    robot: Robot, device: str, baud: int, closed: threading.Event, lost: Callable[[str], None]
) -> threading.Thread:
    """Serve the serial line in a thread; if the line itself fails (the device went away), `lost(reason)`
    is called: robotd then exits with an error, so that its supervisor restarts it, rather than run on deaf."""
    import serial

    line = serial.serial_for_url(device, baudrate=baud, timeout=IDLE_S)
    # Read what has arrived, or wait (up to IDLE_S) for one byte: a request is answered when it is whole, not
    # when the read's timeout runs out.
    read = lambda: line.read(max(1, line.in_waiting))

    def serve() -> None:
        try:
            serve_stream(robot, read, line.write, closed, device)
        except OSError as exc:  # pyserial's SerialException is an OSError
            lost(f"serial line {device} failed: {exc}")

    thread = threading.Thread(target=serve, name="serial", daemon=True)
    thread.start()
    return thread
