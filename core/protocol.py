"""The host <-> robot wire format: framed JSON messages over any byte stream (docs/protocol.md).

    frame = MAGIC "RB" | version u8 | kind u8 | length u32 LE | payload (length bytes, UTF-8 JSON) | crc32 u32 LE

The CRC32 (zlib) covers version, kind, length and payload. The decoder is incremental and never raises on
input: bytes before a magic are skipped, and a frame with a bad CRC, an unknown version or kind, an
oversized length or a payload that is not a JSON object is reported as a `BadFrame` and decoding resumes at
the next magic after its start. A truncated frame waits for more bytes; when the link has been idle with a
partial frame pending (a corrupted length can make a frame look longer than it is), `expire` drops it and
decodes what follows.

Both ends also share the protocol's limits (payload, upload size, controller names) and the token file of
the TCP link's HMAC challenge-response.
"""

from __future__ import annotations

import json
import re
import socketserver
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import FileFormatError

MAGIC = b"RB"
VERSION = 1
HEADER = struct.Struct("<2sBBI")  # magic, version, kind, payload length
CRC = struct.Struct("<I")
MAX_PAYLOAD = 256 * 1024
REQUEST, REPLY = 1, 2
KINDS = (REQUEST, REPLY)
IDLE_S = 0.5  # a partial frame pending this long on a quiet line is given up
MAX_UPLOAD = 1024 * 1024  # the largest controller file a robot stores
MAX_DIGITS = 32  # digits of an integer in a payload
CONTROLLER_NAME = re.compile(r"^[A-Za-z0-9_.+-]{1,64}$")  # the name a controller is stored under


@dataclass(frozen=True)
class Frame:
    kind: int
    message: dict[str, Any]


@dataclass(frozen=True)
class BadFrame:
    reason: str


def encode(kind: int, message: dict[str, Any]) -> bytes:
    payload = json.dumps(message, separators=(",", ":")).encode()
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"message of {len(payload)} bytes exceeds the {MAX_PAYLOAD}-byte frame limit")
    header = HEADER.pack(MAGIC, VERSION, kind, len(payload))
    return header + payload + CRC.pack(zlib.crc32(header[2:] + payload))


class Decoder:
    def __init__(self) -> None:
        self._buffer = bytearray()

    def feed(self, data: bytes) -> Iterator[Frame | BadFrame]:
        """Add bytes; yield every complete frame (or bad frame) they finish."""
        self._buffer += data
        while True:
            start = self._buffer.find(MAGIC)
            if start < 0:
                del self._buffer[: max(0, len(self._buffer) - len(MAGIC) + 1)]  # keep a possible half magic
                return
            del self._buffer[:start]
            if len(self._buffer) < HEADER.size:
                return
            _, version, kind, length = HEADER.unpack_from(self._buffer)
            if length > MAX_PAYLOAD:
                yield self._skip(f"frame length {length} exceeds the {MAX_PAYLOAD}-byte limit")
                continue
            end = HEADER.size + length + CRC.size
            if len(self._buffer) < end:
                return  # truncated so far: wait for the rest
            body = bytes(self._buffer[2 : HEADER.size + length])
            (crc,) = CRC.unpack_from(self._buffer, HEADER.size + length)
            if zlib.crc32(body) != crc:
                yield self._skip("bad CRC")
                continue
            payload = bytes(self._buffer[HEADER.size : HEADER.size + length])
            del self._buffer[:end]
            if version != VERSION:
                yield BadFrame(f"protocol version {version} (this robot speaks {VERSION})")
            elif kind not in KINDS:
                yield BadFrame(f"unknown frame kind {kind}")
            else:
                yield _parsed(kind, payload)

    @property
    def pending(self) -> bool:
        """Bytes of an unfinished frame are waiting."""
        return self._buffer.startswith(MAGIC)

    def expire(self) -> list[Frame | BadFrame]:
        """The link went idle: give up on every pending partial frame (one can hide another behind its
        magic) and decode the frames that the bytes after them hold."""
        results: list[Frame | BadFrame] = []
        while self.pending:
            results.append(self._skip("truncated frame"))
            results += self.feed(b"")
        return results

    def _skip(self, reason: str) -> BadFrame:
        del self._buffer[: len(MAGIC)]  # resynchronise at the next magic after this one
        return BadFrame(reason)


def _parsed(kind: int, payload: bytes) -> Frame | BadFrame:
    """A payload as a frame, or why not: JSON as Python writes it (NaN and Infinity included), in UTF-8 only,
    integers of at most MAX_DIGITS digits, nesting within Python's recursion limit."""
    try:
        text = payload.decode("utf-8")
    except UnicodeDecodeError as exc:
        return BadFrame(f"payload is not UTF-8 (byte {exc.start})")
    try:
        message = json.loads(text, parse_int=_integer)
    except RecursionError:
        return BadFrame("payload nests too deeply")
    except ValueError as exc:  # not JSON, or an integer too long
        return BadFrame(f"payload is not JSON: {str(exc)[:80]}")
    return Frame(kind, message) if isinstance(message, dict) else BadFrame("payload is not a JSON object")


def _integer(digits: str) -> int:
    if len(digits.lstrip("-")) > MAX_DIGITS:
        raise ValueError(f"an integer of {len(digits)} digits (at most {MAX_DIGITS})")
    return int(digits)


class TcpServer(socketserver.ThreadingTCPServer):
    """The link's and the lab's servo socket's server: a thread per connection, rebinding a port in TIME_WAIT
    at once (a restarted robotd must not wait a minute for its port)."""

    allow_reuse_address = True
    daemon_threads = True


def read_token(path: str | None) -> bytes | None:
    """The shared secret of the TCP link's HMAC challenge-response (robotd and robotctl read the same file)."""
    if path is None:
        return None
    token = Path(path).read_bytes().strip()
    if len(token) < 16:
        raise FileFormatError(f"{path}: the token must be at least 16 bytes")
    return token
