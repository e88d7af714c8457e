"""What robotd accepts: every command's fields, with their types, ranges and sizes, checked before the
command acts, so that a bad request is an error reply naming the field and nothing is stored or moved.

A request is `{"id": ..., "cmd": ..., fields}`. `check` returns the fields with the defaults filled in, or
raises a CommandError that names the command, the field, the value (shortened) and what was expected. An
unknown field is refused like a wrong one: a misspelt `duraton` must not start a 60-s trial. Rules that
need the robot's state (a hinge id of this body, a stored name) stay with the command.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..core.errors import CommandError
from ..core.files import suggestions
from ..core.protocol import CONTROLLER_NAME, MAX_PAYLOAD, MAX_UPLOAD

REQUIRED = object()
ENVELOPE = ("id", "cmd")
HEX64 = re.compile(r"[0-9a-f]{64}")
BASE64 = re.compile(r"[A-Za-z0-9+/]*={0,2}")
MAX_ID = 64  # characters of a string id; an integer id is within +-2**53 (exact in every JSON reader)


@dataclass(frozen=True)
class Field:
    kinds: tuple[type, ...]
    expected: str  # what the error says a good value is
    ok: Callable[[Any], object] = lambda value: True
    default: Any = REQUIRED


def number(expected: str, ok: Callable[[float], bool], default: Any = REQUIRED) -> Field:
    return Field((int, float), expected, ok, default)


def flag(default: bool) -> Field:
    return Field((bool,), "true or false", default=default)


NAME = Field((str,), "1-64 letters, digits or _.+-", CONTROLLER_NAME.fullmatch)
NO_FIELDS: dict[str, Field] = {}
COMMANDS: dict[str, dict[str, Field]] = {
    "challenge": NO_FIELDS,
    "auth": {"hmac": Field((str,), "64 lower-case hex digits (HMAC-SHA256 of the nonce)", HEX64.fullmatch)},
    "hello": NO_FIELDS,
    "heartbeat": NO_FIELDS,
    "list": NO_FIELDS,
    "status": NO_FIELDS,
    "stop": NO_FIELDS,
    "neutral": NO_FIELDS,
    "relax": NO_FIELDS,
    "get_calibration": NO_FIELDS,
    "upload": {
        "name": NAME,
        "sha256": Field((str,), "64 lower-case hex digits (SHA-256 of the whole file)", HEX64.fullmatch),
        "index": Field((int,), f"a chunk index 0 .. {MAX_UPLOAD}", lambda v: 0 <= v <= MAX_UPLOAD),
        "data": Field((str,), f"base64 text of at most {MAX_PAYLOAD} characters",
                      lambda v: len(v) <= MAX_PAYLOAD and len(v) % 4 == 0 and BASE64.fullmatch(v), ""),
        "last": flag(False),
    },
    "delete": {"name": NAME},
    "get": {"name": NAME},
    "start": {
        "name": Field((str,), NAME.expected, NAME.ok, None),
        "direction": number("degrees in [-180, 180]", lambda v: -180 <= v <= 180, None),
        "duration": number("seconds in (0, 3600]", lambda v: 0 < v <= 3600, 60.0),
        "delay": number("seconds in [0, 60]", lambda v: 0 <= v <= 60, 0.0),
        "heartbeat": flag(False),
    },
    "log": {
        "offset": Field((int,), "a tick index >= 0", lambda v: 0 <= v < 2**31, 0),
        "arrays": flag(True),
    },
    "set_calibration": {"calibration": Field((dict,), 'an object {"servos": {hinge id: {...}}}')},
    "set_pulse": {
        "hinge": Field((str,), "a hinge id", lambda v: len(v) <= 64),
        "pulse_us": number("a pulse width in us, 0 .. 100000", lambda v: 0 <= v <= 100_000),
    },
}


def reply_id(message: dict) -> int | str | None:
    """The request's id, echoed in its reply when it is a usable one (else null: an id is never trusted to
    fit a reply frame)."""
    value = message.get("id")
    if isinstance(value, bool):
        return None
    if isinstance(value, int) and abs(value) <= 2**53 or isinstance(value, str) and len(value) <= MAX_ID:
        return value
    return None


def command(message: dict) -> str:
    """The request's command name, checked against the commands robotd has."""
    if message.get("id") is not None and reply_id(message) is None:
        raise CommandError(f"field 'id': {shown(message['id'])} is not an integer or a string of at most {MAX_ID} characters")
    name = message.get("cmd")
    if not isinstance(name, str) or name not in COMMANDS:
        hint = suggestions([name], COMMANDS) if isinstance(name, str) else ""
        raise CommandError(f"unknown command {shown(name)}: {hint}the commands are {', '.join(COMMANDS)}")
    return name


def check(message: dict) -> dict:
    """The request's fields (the envelope left out), every one checked, defaults filled in."""
    name = command(message)
    fields = COMMANDS[name]
    unknown = [key for key in message if key not in fields and key not in ENVELOPE]
    if unknown:
        raise CommandError(f"{name}: unknown field {shown(unknown[0])}: {suggestions(unknown[:1], fields)}"
                           f"the fields are {', '.join(fields) or 'none'}")
    checked = {}
    for key, field in fields.items():
        if key not in message:
            if field.default is REQUIRED:
                raise CommandError(f"{name}: field {key!r} is missing ({field.expected})")
            checked[key] = field.default
            continue
        value = message[key]
        if field.default is None and value is None:
            checked[key] = None
            continue
        right_kind = isinstance(value, field.kinds) and (not isinstance(value, bool) or bool in field.kinds)
        finite = not isinstance(value, float) or math.isfinite(value)
        if not (right_kind and finite and field.ok(value)):
            raise CommandError(f"{name}: field {key!r}: {shown(value)} is not {field.expected}")
        checked[key] = value
    return checked


def shown(value: Any, limit: int = 60) -> str:
    """A value as an error quotes it: its repr, cut short (a request's value may be a quarter of a megabyte)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**limit:
        return f"an integer of about {int(value.bit_length() * math.log10(2)) + 1} digits"  # no repr of a huge one
    text = repr(value)
    return text if len(text) <= limit else f"{text[: limit - 5]}...{text[-2:]}"
