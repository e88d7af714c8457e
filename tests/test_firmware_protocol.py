"""The wire format: round trips, resynchronisation after garbage, and a fuzz that never breaks the decoder."""

import random
import struct
import zlib

import pytest

from robotctl.core.protocol import (
    MAGIC,
    MAX_PAYLOAD,
    REPLY,
    REQUEST,
    BadFrame,
    Decoder,
    Frame,
    encode,
)


def frames(data: bytes, chunk: int | None = None) -> list:
    decoder = Decoder()
    if chunk is None:
        return list(decoder.feed(data))
    out = []
    for i in range(0, len(data), chunk):
        out += decoder.feed(data[i : i + chunk])
    return out


def test_round_trip_whole_and_byte_by_byte():
    messages = [{"id": 1, "cmd": "hello"}, {"id": 2, "cmd": "start", "direction": -20.0, "duration": 60}]
    data = b"".join(encode(REQUEST, m) for m in messages)
    expected = [Frame(REQUEST, m) for m in messages]
    assert frames(data) == expected
    assert frames(data, chunk=1) == expected


def test_layout_is_as_documented():
    data = encode(REPLY, {"ok": True})
    payload = b'{"ok":true}'
    assert data[:2] == MAGIC and data[2] == 1 and data[3] == REPLY
    assert struct.unpack("<I", data[4:8])[0] == len(payload) and data[8 : 8 + len(payload)] == payload
    assert struct.unpack("<I", data[-4:])[0] == zlib.crc32(data[2 : 8 + len(payload)])


def test_garbage_before_and_between_frames_is_skipped():
    good = encode(REQUEST, {"id": 7})
    data = b"noise R" + good + b"\x00\xffRBxx" + good
    result = frames(data)
    assert [f for f in result if isinstance(f, Frame)] == [Frame(REQUEST, {"id": 7})] * 2


def test_bad_crc_is_reported_and_the_next_frame_still_decodes():
    bad = bytearray(encode(REQUEST, {"id": 1}))
    bad[10] ^= 0x01
    result = frames(bytes(bad) + encode(REQUEST, {"id": 2}))
    assert isinstance(result[0], BadFrame) and "CRC" in result[0].reason
    assert result[-1] == Frame(REQUEST, {"id": 2})


def test_oversized_length_is_refused_without_waiting_for_it():
    header = struct.pack("<2sBBI", MAGIC, 1, REQUEST, MAX_PAYLOAD + 1)
    result = frames(header + encode(REQUEST, {"id": 3}))
    assert isinstance(result[0], BadFrame) and "exceeds" in result[0].reason
    assert result[-1] == Frame(REQUEST, {"id": 3})
    with pytest.raises(ValueError, match="exceeds"):
        encode(REQUEST, {"blob": "x" * MAX_PAYLOAD})


def test_a_frame_with_a_corrupted_length_is_given_up_when_the_link_goes_idle():
    bad = bytearray(encode(REQUEST, {"id": 5}))
    bad[4:8] = struct.pack("<I", 5000)  # claims 5000 bytes: it would swallow the frames after it
    decoder = Decoder()
    assert list(decoder.feed(bytes(bad) + encode(REQUEST, {"id": 6}))) == []
    assert decoder.pending
    result = decoder.expire()
    assert isinstance(result[0], BadFrame) and result[-1] == Frame(REQUEST, {"id": 6})
    assert not decoder.pending and decoder.expire() == []


def test_truncated_frame_waits_for_the_rest():
    data = encode(REQUEST, {"id": 4, "pad": "y" * 100})
    decoder = Decoder()
    assert list(decoder.feed(data[:50])) == []
    assert list(decoder.feed(data[50:])) == [Frame(REQUEST, {"id": 4, "pad": "y" * 100})]


@pytest.mark.parametrize(
    "version, kind, payload, reason",
    [
        (2, REQUEST, b"{}", "version 2"),
        (1, 9, b"{}", "kind 9"),
        (1, REQUEST, b"[1, 2]", "not a JSON object"),
        (1, REQUEST, b"\xff\xfe", "not UTF-8"),
        (1, REQUEST, b"[" * 100_000, "nests too deeply"),
        (1, REQUEST, b'{"id": ' + b"7" * 5000 + b"}", "5000 digits"),
    ],
)
def test_well_framed_but_unusable_payloads(version, kind, payload, reason):
    body = struct.pack("<BBI", version, kind, len(payload)) + payload
    data = MAGIC + body + struct.pack("<I", zlib.crc32(body))
    (result,) = frames(data)
    assert isinstance(result, BadFrame) and reason in result.reason


def test_fuzz_random_and_mutated_frames_never_raise_and_good_frames_survive():
    rng = random.Random(1)
    good = [encode(REQUEST, {"id": k, "cmd": "status"}) for k in range(50)]
    decoded = 0
    for trial in range(3000):
        pieces = []
        for _ in range(rng.randint(1, 4)):
            choice = rng.random()
            if choice < 0.3:
                pieces.append(bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 40))))
            elif choice < 0.6:
                frame = bytearray(rng.choice(good))
                for _ in range(rng.randint(1, 3)):
                    frame[rng.randrange(len(frame))] = rng.getrandbits(8)
                pieces.append(bytes(frame))
            else:
                pieces.append(rng.choice(good))
        data = b"".join(pieces)
        decoder = Decoder()
        results = list(decoder.feed(data)) + list(decoder.feed(encode(REQUEST, {"id": "sentinel"})))
        results += decoder.expire()  # the link goes idle: frames whose length was corrupted are given up
        assert not decoder.pending
        assert results[-1] == Frame(REQUEST, {"id": "sentinel"}) or any(
            isinstance(r, Frame) and r.message == {"id": "sentinel"} for r in results
        ), f"trial {trial}: the decoder did not recover"
        decoded += sum(isinstance(r, Frame) for r in results)
    assert decoded > 3000
