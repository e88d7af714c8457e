"""The terminal: keys from it (or any fd) that are never lost, cut or invented, and `ClickTerminal`, the servo
wizard's terminal on the command line.

A terminal sends a key as one character or as an escape sequence (an arrow: ESC [ C), and a held key or a
paste as many at once, in reads of any size: a read may end inside a sequence. `KeySplitter` therefore
keeps an unfinished sequence (and an unfinished UTF-8 character) for the next read instead of turning its
bytes into keys, and only a sequence left unfinished by silence (`ESCAPE_WAIT_S`) ends as it is: a lone
ESC is the Escape key. `KeyReader` reads whatever the fd holds whenever a key is wanted, so keys typed
while the caller is busy wait in the fd and then in its queue; it never flushes input.
"""

from __future__ import annotations

import codecs
import os
import select
import sys
import termios
import threading
import tty
from collections import deque

import click

ESC = "\x1b"
ESCAPE_WAIT_S = 0.05  # a terminal sends a sequence in one go: an ESC this long alone is the Escape key
ARROWS = {"\x1b[C": "right", "\x1b[D": "left", "\x1bOC": "right", "\x1bOD": "left"}  # normal and application mode


def _sequence_end(text: str, start: int) -> int | None:
    """Where the escape sequence at `text[start]` (an ESC) ends, or None while more of it may come.
    CSI (ESC [, parameters and intermediates 0x20-0x3F, a final 0x40-0x7E) and SS3 (ESC O and one
    character) are sequences; ESC before anything else is the Escape key, and what follows a key of its own.
    A CSI broken off by a character it cannot hold ends before that character."""
    i = start + 1
    if i == len(text):
        return None
    if text[i] == "O":
        return i + 2 if i + 1 < len(text) else None
    if text[i] != "[":
        return i
    for j in range(i + 1, len(text)):
        code = ord(text[j])
        if 0x40 <= code <= 0x7E:
            return j + 1
        if not 0x20 <= code <= 0x3F:
            return j
    return None


def _escape_key(sequence: str) -> str:
    if sequence == ESC:
        return "escape"
    return ARROWS.get(sequence, "other")


class KeySplitter:
    """The incremental tokenizer: bytes in, in pieces of any size; keys out, each once: a character,
    "enter" (CR, LF or CR LF), "left", "right", "escape", or "other" for any other escape sequence (so its
    bytes are never read as keys such as [ or ])."""

    def __init__(self) -> None:
        self._decoder = codecs.getincrementaldecoder("utf-8")(errors="replace")
        self._text = ""  # decoded, not yet a key: the start of an escape sequence
        self._after_cr = False  # the LF of a CR LF may come in the next read

    @property
    def pending(self) -> bool:
        """Whether the input so far ends inside a key, which the next bytes or `flush` completes."""
        return bool(self._text) or bool(self._decoder.getstate()[0])

    def feed(self, data: bytes) -> list[str]:
        """The keys `data` completes; an unfinished key at its end is kept."""
        self._text += self._decoder.decode(data)
        keys, i = [], 0
        while i < len(self._text):
            char = self._text[i]
            if char == ESC:
                end = _sequence_end(self._text, i)
                if end is None:
                    break
                keys.append(_escape_key(self._text[i:end]))
                i, self._after_cr = end, False
                continue
            if not (char == "\n" and self._after_cr):
                keys.append("enter" if char in "\r\n" else char)
            self._after_cr = char == "\r"
            i += 1
        self._text = self._text[i:]
        return keys

    def flush(self) -> list[str]:
        """Input has gone quiet (or ended): an unfinished key ends as it is (a lone ESC: "escape")."""
        text = self._text + self._decoder.decode(b"", final=True)
        self._text = ""
        if not text:
            return []
        if text.startswith(ESC):
            return [_escape_key(text)]
        return list(text)  # the replacement character of a cut UTF-8 character


class KeyReader:
    """Keys from `fd` (a terminal in cbreak mode, a pipe, a pty), each read taking all the fd holds.
    `interrupt`, from any thread, makes a pending or any later `key` raise KeyboardInterrupt."""

    def __init__(self, fd: int, escape_wait_s: float = ESCAPE_WAIT_S) -> None:
        self.fd, self.escape_wait_s = fd, escape_wait_s
        self._splitter = KeySplitter()
        self._keys: deque[str] = deque()
        self._ended = False
        self._interrupted = threading.Event()
        self._wake_r, self._wake_w = os.pipe()  # `interrupt` writes to it: a waiting select returns at once

    def key(self) -> str:
        """The next key (as `KeySplitter` names it); EOFError once the fd is at its end and every key read."""
        while True:
            if self._interrupted.is_set():
                raise KeyboardInterrupt
            if self._keys:
                return self._keys.popleft()
            if self._ended:
                raise EOFError
            self._read()

    def _read(self) -> None:
        wait = self.escape_wait_s if self._splitter.pending else None
        ready, _, _ = select.select([self.fd, self._wake_r], [], [], wait)
        if self._wake_r in ready:
            return
        if not ready:
            self._keys.extend(self._splitter.flush())
            return
        data = os.read(self.fd, 4096)
        if data:
            self._keys.extend(self._splitter.feed(data))
        else:
            self._keys.extend(self._splitter.flush())
            self._ended = True

    def interrupt(self) -> None:
        self._interrupted.set()
        os.write(self._wake_w, b"\0")

    def close(self) -> None:
        """Closes the wake pipe (not `fd`, which is the caller's)."""
        os.close(self._wake_r)
        os.close(self._wake_w)


class ClickTerminal:
    """The terminal for people: stdin in cbreak mode for the whole session (echo off, so keys typed while the
    robot moves do not litter the screen; entered and left without flushing input, so no typed key is lost),
    keys from a `KeyReader` on it, lines by click.echo. Ctrl-C stays a signal (KeyboardInterrupt wherever
    the wizard is); the previous mode is restored however the session ends."""

    def __init__(self) -> None:
        self._status_open = False

    def __enter__(self) -> ClickTerminal:
        fd = sys.stdin.fileno()
        self._saved = termios.tcgetattr(fd)
        tty.setcbreak(fd, termios.TCSANOW)
        self._reader = KeyReader(fd)
        return self

    def __exit__(self, *exc) -> None:
        termios.tcsetattr(self._reader.fd, termios.TCSADRAIN, self._saved)  # drains output; input stays
        self._reader.close()
        if self._status_open:
            click.echo("")

    def show(self, text: str) -> None:
        if self._status_open:
            click.echo("")
            self._status_open = False
        click.echo(text)

    def status(self, text: str) -> None:
        click.echo(f"\r{text}\x1b[K", nl=False)
        self._status_open = True

    def key(self) -> str:
        key = self._reader.key()
        if key == "\x03":
            raise KeyboardInterrupt
        if key == "\x04":
            raise EOFError
        return key

    def interrupt(self) -> None:
        self._reader.interrupt()
