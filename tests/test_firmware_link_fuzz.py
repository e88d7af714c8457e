"""The running robotd under fuzz: more than 10,000 random, corrupted and ill-typed frames over TCP (before and
after authentication) and over the serial line. It stays alive, keeps answering, commands no pulse and
changes no stored file; every ill-typed request gets an error reply of its own (never an internal error)."""

from __future__ import annotations

import base64
import hashlib
import json
import random
import struct
import threading
import zlib

from support import HINGE, TOKEN, VALID, controller_bytes, link, request_fields, wait_until

from robotctl.core.contract import (
    COMMANDS,
    Calibration,
    GetCalibration,
    GetStatus,
    Hello,
    SetCalibration,
    Upload,
)
from robotctl.core.protocol import (
    CRC,
    HEADER,
    MAGIC,
    REPLY,
    REQUEST,
    VERSION,
    Decoder,
    Frame,
    encode,
)
from robotctl.core.pulses import ServoCalibration

# Values each field kind refuses (as JSON text: NaN, Infinity and oversized numbers cannot be written by
# json.dumps), so that a request with one of them is never carried out: the fuzz must not move a servo.
BAD_NUMBERS = [
    "NaN",
    "Infinity",
    "-Infinity",
    "1e999",
    "-1e999",
    '"12"',
    "true",
    "null",
    "[1]",
    '{"a": 1}',
    "[" * 40 + "]" * 40,
    "1" + "0" * 40,
    "7" * 5000,
    "1e6",
    "-181",
    '"\\u00e9"',
]
BAD_STRINGS = [
    "3",
    '""',
    '"\\u00e9\\u4e2d"',
    '"\\ud800"',
    '"../etc/passwd"',
    '"' + "a" * 65 + '"',
    "[]",
    "true",
    "1e999",
    '{"servos": 1}',
    '"' + "x" * 300 + '"',
    "[" * 2000 + "]" * 2000,
]
BAD_FLAGS = ["1", '"true"', "[]", "NaN", "0", '"\\u00e9"']
BAD_OBJECTS = [
    "[]",
    '"x"',
    "NaN",
    "{}",
    '{"servos": []}',
    '{"servos": {"%s": {"offset_us": "abc"}}}' % HINGE,
    '{"servos": {"%s": {"offset_us": NaN}}}' % HINGE,
    '{"servos": {"%s": {"offset_us": 1e999}}}' % HINGE,
    '{"servos": {"%s": {"offsett_us": 1}}}' % HINGE,
    '{"servos": {"Nope": {}}}',
    '{"servoz": {}}',
]
BAD_HMACS = [
    '"' + "\u00e9" * 64 + '"',
    '"' + "0" * 63 + '"',
    "64",
    "null",
    '"' + "G" * 64 + '"',
    '"\\ud800' + "0" * 63 + '"',
]
BAD_IDS = ['"' + "i" * 100 + '"', "[1]", '{"a": 1}', "1e999", "true", str(2**60), "NaN"]


def bad_values(command: str, field: str) -> list[str]:
    kind = request_fields(command)[field][0]
    if command == "auth":
        return BAD_HMACS
    return {"object": BAD_OBJECTS, "flag": BAD_FLAGS, "number": BAD_NUMBERS, "string": BAD_STRINGS}[kind]


def frame(payload: bytes, kind: int = REQUEST) -> bytes:
    header = HEADER.pack(MAGIC, VERSION, kind, len(payload))
    return header + payload + CRC.pack(zlib.crc32(header[2:] + payload))


def ill_typed(rng: random.Random, serial: bool) -> bytes:
    """A well-framed request of a random command with one field spoilt: a bad value, a misspelt or unknown
    field, or a bad id. Never one that could act (the serial line and an authenticated TCP session carry
    them out)."""
    command = rng.choice([c for c in COMMANDS if not (serial and c in ("challenge", "auth"))])
    fields = {key: json.dumps(value) for key, value in VALID.get(command, {}).items()}
    spoil = rng.random()
    if spoil < 0.7 and fields:
        field = rng.choice(sorted(fields))
        fields[field] = rng.choice(bad_values(command, field))
    elif spoil < 0.85:
        fields[rng.choice(["duraton", "nmae", "x", "\u00e9", "cmd2", "pulse"])] = "1"
    else:
        if command in ("start", "set_pulse", "set_calibration", "neutral", "upload"):  # a bad id alone would let it act
            fields["fuzz_extra"] = "1"
        fields["id"] = rng.choice(BAD_IDS)
    fields.setdefault("id", str(rng.randrange(1000)))
    body = ",".join(f'"{key}":{value}' for key, value in [("cmd", json.dumps(command)), *fields.items()])
    return frame(("{" + body + "}").encode())


def fuzz(rng: random.Random, serial: bool) -> bytes:
    """One fuzz frame: ill-typed (half), random bytes, a good frame corrupted, cut short, or not a request."""
    choice = rng.random()
    if choice < 0.5:
        return ill_typed(rng, serial)
    if choice < 0.65:
        return bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 64)))
    good = bytearray(
        encode(REQUEST, {"id": rng.randrange(100), "cmd": rng.choice(["status", "hello", "list", "get_calibration"])})
    )
    if choice < 0.8:
        for _ in range(rng.randint(1, 4)):
            good[rng.randrange(len(good))] = rng.getrandbits(8)
        return bytes(good)
    if choice < 0.9:
        return bytes(good[: rng.randrange(1, len(good))])
    payloads = [b"[1, 2]", b"\xff\xfe{}", b'"text"', b"{" * 5000, b'{"cmd": "hello"', struct.pack("<d", rng.random())]
    return frame(rng.choice(payloads), rng.choice([REQUEST, REPLY, 7]))


class Replies:
    """Reads a link's replies while frames are sent (so neither side blocks): counts them, and keeps the
    errors that say a request tripped robotd itself."""

    def __init__(self, line) -> None:
        self.line, self.count, self.internal, self.marks = line, 0, [], set()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        decoder = Decoder()
        while not self.stop.is_set():
            for item in decoder.feed(self.line.read(max(1, self.line.in_waiting))):
                if isinstance(item, Frame):
                    self.count += 1
                    if "internal error" in str(item.message.get("error", "")):
                        self.internal.append(item.message)
                    if isinstance(item.message.get("id"), str) and item.message["id"].startswith("mark"):
                        self.marks.add(item.message["id"])

    def wait_for(self, mark: str, timeout: float = 30.0) -> bool:
        return wait_until(lambda: mark in self.marks, timeout)


def stored_files(state_dir) -> dict[str, bytes]:
    return {
        str(p.relative_to(state_dir)): p.read_bytes()
        for p in sorted(state_dir.rglob("*"))
        if p.is_file() and p.name not in ("robotd.log", "pulses.json")
    }


def test_more_than_ten_thousand_fuzzed_frames_over_both_links(robotd):
    with link(robotd.tcp_url) as host:
        host.authenticate(TOKEN.encode())
        data = controller_bytes(direction=40.0)  # a stored controller the fuzz must leave alone (and must not start)
        host.send(
            Upload(
                name="plus40",
                sha256=hashlib.sha256(data).hexdigest(),
                index=0,
                data=base64.b64encode(data).decode(),
                last=True,
            )
        )
        servos = {h: ServoCalibration(offset_us=4.0) for h in host.send(GetCalibration()).mappings}
        host.send(SetCalibration(Calibration(servos=servos)))
    before = stored_files(robotd.state_dir)
    rng = random.Random(12)
    sent = 0
    for name, url, count, authenticate in [
        ("tcp, not authenticated", robotd.tcp_url, 3000, False),
        ("tcp, authenticated", robotd.tcp_url, 4000, True),
        ("serial", robotd.serial_url, 4000, False),
    ]:
        with link(url) as host:
            if authenticate:
                host.authenticate(TOKEN.encode())
            replies = Replies(host.line)
            for k in range(count):
                host.line.write(fuzz(rng, serial=url == robotd.serial_url))
                if (
                    k % 500 == 499
                ):  # answered, at the latest once the line is idle and a partial frame before it is given up
                    host.line.write(encode(REQUEST, {"id": f"mark{k}", "cmd": "status"}))
                    assert replies.wait_for(f"mark{k}"), f"{name}: no answer after {k + 1} fuzz frames"
            sent += count
            replies.stop.set()
            replies.thread.join(timeout=5)
            assert replies.internal == [], f"{name}: requests tripped robotd: {replies.internal[:3]}"
            assert replies.count >= count // 3, f"{name}: only {replies.count} replies to {count} frames"
        assert robotd.process.poll() is None, f"robotd died during the {name} fuzz"
    assert sent >= 10_000
    with link(robotd.tcp_url) as host:
        host.authenticate(TOKEN.encode())
        assert host.send(Hello()).robot == "spider9-a"
        assert host.send(GetStatus()).running is False
    assert stored_files(robotd.state_dir) == before  # no controller, calibration or upload changed
    robotd.process.terminate()
    assert robotd.process.wait(timeout=15) == 0
    assert json.loads(robotd.record.read_text())["0x40"] == []  # not one pulse commanded
    assert "Traceback" not in robotd.log.read_text()
