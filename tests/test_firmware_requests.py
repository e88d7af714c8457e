"""Every field of every command checked before the command acts: a bad value, a missing or unknown field gets
an error reply naming the command and the field; nothing is stored and no servo moves. The link's session
checks `auth` the same way before authentication, and a bug in a handler is an error reply, not a dead link."""

from __future__ import annotations

import dataclasses
import logging
import math
import socket
import threading

import pytest
from support import VALID, request_fields

from robotctl.core.contract import COMMANDS, List
from robotctl.core.protocol import REQUEST, Decoder, Frame, encode
from robotctl.firmware.server import Session, serve_stream

BAD = {  # per kind of field: values no field of that kind accepts
    "number": ["12", True, None, [1], {"a": 1}, math.nan, math.inf, -math.inf, 10**40, -(10**40), 1e6, "\u00e9"],
    "string": [3, " ", "\u00e9\u4e2d", "\ud800", "../etc/passwd", "a" * 65, [], True, 1.5, {"servos": 1}, "x" * 301],
    "flag": [1, "true", [], 0, None, math.nan],
    "object": [[], "x", 1, None, True],
}


def kind(command: str, field: str) -> str:
    return request_fields(command)[field][0]


def files(directory) -> dict:
    return {str(p): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


CASES = [
    (command, field)
    for command in COMMANDS
    if command not in ("challenge", "auth")
    for field in request_fields(command)
]


@pytest.mark.parametrize("command, field", CASES)
def test_every_bad_value_of_every_field_is_refused_naming_it(robot, command, field):
    before = files(robot.config.state_dir)
    robot.chip.history.clear()
    for value in BAD[kind(command, field)]:
        if value is None and request_fields(command)[field][1] is None:
            continue  # null is "not given" for start's name and direction
        reply = robot.handle({"id": 5, "cmd": command, **VALID.get(command, {}), field: value})
        assert reply["ok"] is False and reply["id"] == 5, (field, value)
        assert reply["error"].startswith(f"{command}: field {field!r}: "), (value, reply["error"])
        assert len(reply["error"]) < 300  # a huge value is quoted shortened
    assert robot.chip.history == [] and files(robot.config.state_dir) == before


@pytest.mark.parametrize("command", [c for c in COMMANDS if c not in ("challenge", "auth")])
def test_an_unknown_field_is_refused_with_a_suggestion(robot, command):
    robot.chip.history.clear()
    reply = robot.handle({"cmd": command, **VALID.get(command, {}), "duraton": 5})
    assert reply["ok"] is False and reply["error"].startswith(f"{command}: unknown field 'duraton'")
    if command == "start":
        assert "did you mean 'duration'" in reply["error"]
    assert robot.chip.history == [] and not robot.running


@pytest.mark.parametrize(
    "command, field",
    [
        (c, f)
        for c in COMMANDS
        for f, (_, default) in request_fields(c).items()
        if default is dataclasses.MISSING and c != "auth"
    ],
)
def test_a_missing_field_is_named(robot, command, field):
    request = {"cmd": command, **VALID[command]}
    del request[field]
    reply = robot.handle(request)
    assert reply["ok"] is False and reply["error"].startswith(f"{command}: field {field!r} is missing")


@pytest.mark.parametrize(
    "servos, message",
    [
        (
            {"Leg00Joint": {"offset_us": "abc"}},
            "field 'calibration.servos.Leg00Joint.offset_us': 'abc' is not a finite number",
        ),
        ({"Leg00Joint": {"offset_us": math.nan}}, "offset_us': nan is not a finite number"),
        ({"Leg00Joint": {"offset_us": math.inf}}, "not a finite number"),
        ({"Leg00Joint": {"offset_us": 900.0}}, "outside"),
        ({"Leg00Joint": {"safe_min_us": 100.0}}, "outside the servo's"),
        ({"Leg00Joint": {"direction": True}}, "True is not +1 or -1"),
        (
            {"Leg00Joint": {"offsett_us": 1.0}},
            "unknown field 'calibration.servos.Leg00Joint.offsett_us': did you mean 'offset_us'",
        ),
        ({"Leg00Joint": [1]}, "[1] is not a table of offset_us, direction, safe_min_us, safe_max_us"),
        ({"Nope": {}}, "every hinge"),
    ],
)
def test_a_calibration_is_checked_for_every_hinge_before_it_is_written(robot, servos, message):
    hinges = [o.hinge_id for o in robot.topology.oscillators]
    request = {h: {} for h in hinges}
    request.update(servos)
    if "Nope" in servos:
        del request[hinges[0]]
    reply = robot.handle({"cmd": "set_calibration", "calibration": {"servos": request}})
    assert reply["ok"] is False and message in reply["error"], reply["error"]
    assert not robot.config.calibration_file.exists()
    assert (
        robot.handle({"cmd": "set_calibration", "calibration": {"servos": {h: {} for h in hinges}, "extra": 1}})["ok"]
        is False
    )


def test_a_bad_id_is_named_and_not_echoed(robot):
    reply = robot.handle({"id": "i" * 100, "cmd": "status"})
    assert reply == {"id": None, "ok": False, "error": reply["error"]} and reply["error"].startswith("field 'id': ")


@pytest.mark.parametrize("value", ["\u00e9" * 64, "0" * 63, 64, None, "G" * 64, ["0" * 64]])
def test_auth_with_an_ill_typed_hmac_is_refused_before_authentication(robot, value):
    session = Session(b"a-shared-secret-of-the-lab-1234", "test")
    session.handle(robot, {"cmd": "challenge"})
    reply = session.handle(robot, {"id": 1, "cmd": "auth", "hmac": value})
    assert reply["ok"] is False and reply["error"].startswith("auth: field 'hmac'") and not session.authenticated
    assert session.handle(robot, {"cmd": "start", "direction": 0})["error"].startswith("authentication required")


def test_a_bug_in_a_command_is_an_error_reply_and_the_link_keeps_serving(robot, monkeypatch, caplog):
    monkeypatch.setitem(robot._handlers, List, lambda request: 1 / 0)
    host, robot_end = socket.socketpair()
    robot_end.settimeout(0.1)
    closed = threading.Event()

    def read() -> bytes:
        try:
            return robot_end.recv(65536) or closed.set() or b""
        except TimeoutError:
            return b""

    server = threading.Thread(target=serve_stream, args=(robot, read, robot_end.sendall, closed, "test"), daemon=True)
    with caplog.at_level(logging.ERROR, logger="robotd"):
        server.start()
        host.sendall(encode(REQUEST, {"id": 1, "cmd": "list"}) + encode(REQUEST, {"id": 2, "cmd": "hello"}))
        decoder, replies = Decoder(), []
        while len(replies) < 2:
            replies += [item.message for item in decoder.feed(host.recv(65536)) if isinstance(item, Frame)]
    assert replies[0]["id"] == 1 and "internal error in robotd (ZeroDivisionError)" in replies[0]["error"]
    assert replies[1]["id"] == 2 and replies[1]["ok"] and server.is_alive()
    assert "ZeroDivisionError" in caplog.text and "Traceback" in caplog.text  # the bug keeps its traceback
    host.close()
    server.join(timeout=5)
