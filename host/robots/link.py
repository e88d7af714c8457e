"""The host side of the link protocol (docs/protocol.md) over pyserial: a serial device or socket://host:port.

`Link.send` sends one request of the contract (`core.contract`) and waits for the reply with its id, returned as
the command's reply type. A timeout or a corrupted reply frame fails the attempt; an idempotent request is then
sent again with a new id (a late reply to an earlier attempt of the same call is still accepted); one that must
not run twice (`start`, its `retry` false) is not. Calls from several threads (a trial's heartbeats beside its
frame loop) take turns: one request and its reply at a time. `connect` opens a registry entry's link,
authenticates when the robot asks for it, and refuses a robot whose body is not the registry's.
"""

from __future__ import annotations

import hashlib
import hmac
import threading
import time
from typing import Self

import serial

from ...core.contract import Auth, Challenge, Hello, Identity, R, Request
from ...core.errors import FileFormatError, LinkError, NoReply, RobotRefused
from ...core.protocol import (
    IDLE_S,
    REPLY,
    REQUEST,
    BadFrame,
    Decoder,
    encode,
    read_token,
)
from ...core.schema import dump, load
from ...core.topology import topology
from .registry import RegistryError, RobotEntry

AUTH_REQUIRED = "authentication required"  # the robot's refusal before a token-protected session is opened


def _check(url: str) -> str:
    """What a person should check when `url` does not work."""
    if url.startswith("socket://"):
        return "check that the robot is on the network and robotd is running and listening on that port"
    return "check the cable, the device path and that robotd serves this serial line"


class Link:
    def __init__(
        self, url: str, baudrate: int = 115200, timeout: float = 5.0, retries: int = 3, name: str | None = None
    ) -> None:
        self.url, self.timeout, self.retries = url, timeout, retries
        self.name = name or url
        self.hello: Identity | None = None
        self._decoder = Decoder()
        self._next_id = 0
        self._turn = threading.RLock()  # one request and its reply at a time; re-entrant for `authenticate`
        try:
            self.line = serial.serial_for_url(url, baudrate=baudrate, timeout=min(IDLE_S, timeout))  # one read's wait
        except (OSError, ValueError) as exc:  # pyserial's SerialException is an OSError
            raise LinkError(f"{self.name}: cannot open the link {url}: {exc}; {_check(url)}") from None

    def send(self, request: Request[R], retry: bool | None = None) -> R:
        """One request; its reply as the command's reply type (`core.contract`), or RobotRefused (not ok),
        NoReply, or a LinkError when the reply is not what the contract says (another robotd version).
        `retry`: whether to send it again after a lost reply (default: the request's own `retry`)."""
        reply = self._exchange(request.command, dump(request), request.retry if retry is None else retry)
        fields = {k: v for k, v in reply.items() if k not in ("id", "ok")}
        return load(
            request.Reply,
            fields,
            f"{self.name}'s reply to {request.command!r} (is robotd of another version?)",
            LinkError,
        )

    def _exchange(self, cmd: str, fields: dict, retry: bool) -> dict:
        """One request's reply message (ok), or RobotRefused (not ok) or NoReply."""
        attempts, ids = 1 + (self.retries if retry else 0), set()
        for _ in range(attempts):
            with self._turn:
                self._next_id += 1
                ids.add(self._next_id)
                self._write(encode(REQUEST, {"id": self._next_id, "cmd": cmd, **fields}))
                reply = self._receive(ids)
            if reply is not None:
                if reply.get("ok") is not True:
                    error = str(reply.get("error", ""))
                    raise RobotRefused(f"{self.name} refused {cmd!r}: {error}", error)
                return reply
        outcome = "" if retry else f"; {cmd!r} may or may not have been carried out"
        raise NoReply(
            f"{self.name} at {self.url} does not answer {cmd!r} ({attempts} attempt(s) of {self.timeout:g} "
            f"s){outcome}; {_check(self.url)}"
        )

    def authenticate(self, token: bytes) -> None:
        """Challenge-response (HMAC-SHA256 of the robot's nonce). `auth` is not retried (a nonce allows one
        try); a lost auth reply repeats the whole exchange with a fresh challenge."""
        for attempt in range(1 + self.retries):
            nonce = bytes.fromhex(self.send(Challenge()).nonce)
            try:
                self.send(Auth(hmac.new(token, nonce, hashlib.sha256).hexdigest()))
                return
            except NoReply:
                if attempt == self.retries:
                    raise
            except RobotRefused as exc:
                raise RobotRefused(
                    f"wrong token for {self.name}: the robot refused authentication", exc.error
                ) from None

    def _write(self, frame: bytes) -> None:
        try:
            self.line.write(frame)
        except OSError as exc:
            raise LinkError(f"{self.name}: lost the link {self.url}: {exc}; {_check(self.url)}") from None

    def _receive(self, ids: set[int]) -> dict | None:
        """The reply to one of `ids`, or None on a timeout or a bad frame. Other replies (late answers to
        earlier calls, errors about garbage) are skipped."""
        deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline:  # each read waits at most the line's poll timeout
            try:
                data = self.line.read(max(1, self.line.in_waiting))
            except OSError as exc:
                raise LinkError(f"{self.name}: lost the link {self.url}: {exc}; {_check(self.url)}") from None
            for item in self._decoder.feed(data) if data else self._decoder.expire():
                if isinstance(item, BadFrame):
                    return None
                if item.kind == REPLY and item.message.get("id") in ids:
                    return item.message
        return None

    def close(self) -> None:
        self.line.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def connect(entry: RobotEntry, timeout: float = 5.0, retries: int = 3) -> Link:
    """The entry's link, authenticated if the robot asks for it, after `hello` (kept as `link.hello`) has
    shown that the robot runs the registry's body."""
    token = None
    if entry.token_file is not None:
        try:
            token = read_token(str(entry.token_file))
        except (OSError, FileFormatError) as exc:
            raise RegistryError(
                f"{entry.source}: field 'robots.{entry.name}.token_file': cannot use {entry.token_file}: {exc}"
            ) from None
    link = Link(entry.link, baudrate=entry.baud, timeout=timeout, retries=retries, name=f"robot {entry.name}")
    try:
        link.hello = _hello(link, entry, token)
        expected = topology(entry.body).fingerprint
        if link.hello.fingerprint != expected:
            raise RegistryError(
                f"robot {entry.name} at {entry.link} runs body {link.hello.body!r} ({link.hello.fingerprint}), but "
                f"{entry.source} field 'robots.{entry.name}.body' gives {entry.body.name!r} ({expected}); fix the "
                "registry or the robot's robotd.toml"
            )
    except BaseException:
        link.close()
        raise
    return link


def _hello(link: Link, entry: RobotEntry, token: bytes | None) -> Identity:
    """`hello`, authenticating first if the robot requires it (TCP with a token; the serial line never does)."""
    try:
        return link.send(Hello())
    except RobotRefused as exc:
        if not exc.error.startswith(AUTH_REQUIRED):
            raise
    if token is None:
        raise RobotRefused(
            f"robot {entry.name} requires a token: set robots.{entry.name}.token_file in {entry.source}", AUTH_REQUIRED
        )
    try:
        link.authenticate(token)
    except RobotRefused as exc:
        raise RobotRefused(
            f"wrong token for robot {entry.name} (token file {entry.token_file}): the robot refused authentication",
            exc.error,
        ) from None
    return link.send(Hello())
