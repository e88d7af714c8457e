"""A request off the wire as its contract type (`core.contract`): the envelope (`id`, `cmd`) checked, then every
field (`schema.load`), so that a bad request is an error reply naming the field and nothing is stored or moved.
Rules that need the robot's state (a hinge id of this body, a stored name) stay with the command."""

from __future__ import annotations

from ..core.contract import COMMANDS, Request
from ..core.errors import CommandError
from ..core.files import suggestions
from ..core.schema import load, shown

ENVELOPE = ("id", "cmd")
MAX_ID = 64  # characters of a string id; an integer id is within +-2**53 (exact in every JSON reader)


def reply_id(message: dict) -> int | str | None:
    """The request's id, echoed in its reply when it is a usable one (else null: an id is never trusted to
    fit a reply frame)."""
    value = message.get("id")
    if isinstance(value, bool):
        return None
    if (isinstance(value, int) and abs(value) <= 2**53) or (isinstance(value, str) and len(value) <= MAX_ID):
        return value
    return None


def parse(message: dict) -> Request:
    """The request a message makes, every field checked, defaults filled in."""
    if message.get("id") is not None and reply_id(message) is None:
        raise CommandError(
            f"field 'id': {shown(message['id'])} is not an integer or a string of at most {MAX_ID} characters"
        )
    name = message.get("cmd")
    if not isinstance(name, str) or name not in COMMANDS:
        hint = suggestions([name], COMMANDS) if isinstance(name, str) else ""
        raise CommandError(f"unknown command {shown(name)}: {hint}the commands are {', '.join(COMMANDS)}")
    return load(COMMANDS[name], {k: v for k, v in message.items() if k not in ENVELOPE}, name, CommandError)
