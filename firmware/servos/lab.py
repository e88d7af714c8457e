"""`[driver] type = "lab"`: the servos of a virtual robot in `robotctl lab`'s arena (a simulated body), over a
loopback TCP socket, so robotd runs unchanged against a body that really moves.

On open the bank connects to the arena's servo socket for this robot (`address`), says `hello` with the robot's
name and hinge count and waits for the arena's answer; then every `write` is one frame of the link's framing
(`core.protocol`, a REQUEST) `{"cmd": "pulses", "pulses": [...]}` in hinge order and every `relax` one
`{"cmd": "relax"}` (`core.contract`'s servo messages). The pulses are sent as a PCA9685 at 50 Hz would put them out,
in whole counts of 20000 / 4096 us (about 0.47 deg of a servo at 0.096 deg/us), so the lab's servos get the real
board's resolution. A write is one `sendall` of a small frame with a short timeout: it never holds robotd's control
loop for long, and an arena that is gone is an OSError the loop already handles (it relaxes and ends the trial).
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Sequence
from dataclasses import field

from ...core.body import Body
from ...core.contract import Pulses, ServoHello, ServoRelax, servo_frame
from ...core.errors import ConfigError
from ...core.protocol import REPLY, REQUEST, Decoder, Frame, encode
from ...core.schema import rule, schema
from ..fields import driver_config
from .base import ServoBank

MIN_US, MAX_US = 500.0, 2500.0  # the widest range hobby servos take, as the gpio backend; the pulse map clamps tighter
CONNECT_S = 5.0  # to reach the arena and hear its answer to hello
SEND_S = 1.0  # one frame's send: an arena that takes longer is treated as gone
COUNT_US = 1e6 / 50.0 / 4096  # a PCA9685 count at 50 Hz: the pulse resolution of the board the lab stands for


def _host_port(address: str) -> bool:
    host, _, port = address.rpartition(":")
    return bool(host) and port.isdigit() and 0 < int(port) < 65536


@schema
class Config:
    """`[driver] type = "lab"`: channels (one per hinge, hinge order, checked as pca9685's so a robot's
    robotd.toml runs in the lab by changing the driver table alone; the pulses travel in hinge order), address
    ("HOST:PORT", the arena's servo socket for this robot), robot (its name in the arena)."""

    channels: tuple[int, ...] = rule(
        "a servo board channel 0..15 per hinge, in hinge order", lambda v: all(0 <= c < 16 for c in v)
    )
    address: str = rule('HOST:PORT (the lab arena\'s servo socket, e.g. "127.0.0.1:40123")', _host_port)
    robot: str = rule("the robot's name in the lab arena", lambda v: bool(v.strip()))
    source: str = field(default="robotd.toml", init=False, compare=False)

    @classmethod
    def parse(cls, table: dict, body: Body, source: str) -> Config:
        return driver_config(cls, table, body, source, "channels")

    @property
    def host(self) -> str:
        return self.address.rpartition(":")[0]

    @property
    def port(self) -> int:
        return int(self.address.rpartition(":")[2])

    @property
    def pulse_range_us(self) -> tuple[float, float]:
        return MIN_US, MAX_US

    def open(self) -> LabServos:
        """Connected to the arena, which has accepted this robot; else a ConfigError naming `address` or `robot`."""
        address = f"{self.host}:{self.port}"
        try:
            sock = socket.create_connection((self.host, self.port), timeout=CONNECT_S)
        except OSError as exc:
            raise ConfigError(
                f"{self.source}: field 'driver.address': cannot reach the lab arena at {address} "
                f"({exc.strerror or exc}); is `robotctl lab` running?"
            ) from None
        try:
            sock.sendall(encode(REQUEST, servo_frame(ServoHello(self.robot, len(self.channels)))))
            answer = _reply(sock)
        except OSError as exc:
            sock.close()
            raise ConfigError(
                f"{self.source}: field 'driver.address': the lab arena at {address} did not answer hello "
                f"({exc.strerror or exc})"
            ) from None
        if answer.get("ok") is not True:
            sock.close()
            raise ConfigError(
                f"{self.source}: field 'driver.robot': the lab arena at {address} refused robot {self.robot!r}: "
                f"{answer.get('error')}"
            )
        sock.settimeout(SEND_S)
        return LabServos(sock, len(self.channels), address)


def _reply(sock: socket.socket) -> dict:
    """The arena's first REPLY frame (within the socket's timeout)."""
    decoder = Decoder()
    while True:
        data = sock.recv(4096)
        if not data:
            raise ConnectionError("connection closed")
        for frame in decoder.feed(data):
            if isinstance(frame, Frame) and frame.kind == REPLY:
                return frame.message


class LabServos(ServoBank):
    def __init__(self, sock: socket.socket, count: int, address: str) -> None:
        self.sock, self.count, self.address = sock, count, address
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._lock = threading.Lock()  # the trial thread and the pose hold's timer both write: one frame at a time

    def write(self, pulses_us: Sequence[float]) -> None:
        if len(pulses_us) != self.count:
            raise ValueError(f"expected {self.count} pulse widths, got {len(pulses_us)}")
        for pulse in pulses_us:
            if not MIN_US <= pulse <= MAX_US:  # False for NaN too
                raise ValueError(f"pulse {pulse} us is outside the lab servos' {MIN_US:g}..{MAX_US:g} us")
        self._send(Pulses([round(float(p) / COUNT_US) * COUNT_US for p in pulses_us]))

    def relax(self) -> None:
        self._send(ServoRelax())

    def _send(self, message: Pulses | ServoRelax) -> None:
        frame = encode(REQUEST, servo_frame(message))
        with self._lock:
            try:
                self.sock.sendall(frame)
            except OSError as exc:
                raise ConnectionError(f"the lab arena at {self.address} is gone ({exc.strerror or exc})") from exc

    def close(self) -> None:
        try:
            self.relax()
        except ConnectionError:
            pass  # the arena is gone, and with it every servo it powered: nothing is left to relax
        finally:
            self.sock.close()
