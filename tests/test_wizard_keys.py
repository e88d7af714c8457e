"""The servo wizard's keys: the tokenizer cut at every byte, the reader on pipes and a pty, and the wizard
over a slow link with keys pasted and typed ahead while it waits for robotd, which must store exactly what
the keys asked for."""

import contextlib
import itertools
import os
import termios
import threading
import time
from collections.abc import Iterator
from types import SimpleNamespace

import pexpect
import pytest
from support import ENTER, HINGES, LEFT, RIGHT, Cable, Wizard, stored

from robotctl.core.schema import dump
from robotctl.host.commands.terminal import (
    ESCAPE_WAIT_S,
    ClickTerminal,
    KeyReader,
    KeySplitter,
)

# every key the wizard binds, each way a terminal sends it, and the escape sequences it must not read as keys
STREAM = (
    "+-[]yYnNqQ\x03\x04\x1b[C\x1b[D\x1bOC\x1bOD\r\n\n\r\x1b[1;5C\x1b[A\x1b[3~\x1bOP\x1b+\x1b\x1b[Dé\x1b[1\r"
).encode()
KEYS = [
    *"+-[]yYnNqQ\x03\x04",
    "right",
    "left",
    "right",
    "left",
    "enter",
    "enter",
    "enter",
    "other",
    "other",
    "other",
    "other",
    "escape",
    "+",
    "escape",
    "left",
    "é",
    "other",
    "enter",
]


def split(data: bytes, cuts: tuple[int, ...]) -> list[bytes]:
    """`data` as the reads a terminal might deliver it in, cut at `cuts`."""
    edges = [0, *cuts, len(data)]
    return [data[a:b] for a, b in zip(edges, edges[1:])]


def keys_of(reads: list[bytes]) -> list[str]:
    """The keys one splitter makes of `reads`, which must not end inside a key."""
    splitter = KeySplitter()
    keys = [key for chunk in reads for key in splitter.feed(chunk)]
    assert not splitter.pending
    return keys


def test_the_stream_in_one_read_gives_its_keys():
    assert keys_of([STREAM]) == KEYS


@pytest.mark.parametrize("pieces", [2, 3])
def test_every_cut_of_the_stream_gives_the_same_keys(pieces):
    for cuts in itertools.combinations(range(1, len(STREAM)), pieces - 1):
        assert keys_of(split(STREAM, cuts)) == KEYS, split(STREAM, cuts)


def test_byte_by_byte_gives_the_same_keys():
    assert keys_of([bytes([b]) for b in STREAM]) == KEYS


def test_eleven_right_arrows_in_32_byte_reads_are_eleven_rights():
    held = RIGHT.encode() * 11  # 33 bytes: click.getchar's 32-byte read cut the 11th
    splitter = KeySplitter()
    first = splitter.feed(held[:32])
    assert first == ["right"] * 10 and splitter.pending
    assert first + splitter.feed(held[32:]) == ["right"] * 11 and not splitter.pending


def test_an_unfinished_key_ends_as_it_is_when_flushed():
    splitter = KeySplitter()
    assert splitter.feed(b"\x1b") == [] and splitter.pending
    assert splitter.flush() == ["escape"] and not splitter.pending
    assert splitter.feed(b"\x1b[1;5") == [] and splitter.flush() == ["other"]  # never "[", "1", ";", "5"
    assert splitter.feed("é".encode()[:1]) == [] and splitter.pending
    assert splitter.flush() == ["\ufffd"]
    assert splitter.flush() == []


def test_an_lf_after_a_cr_in_the_next_read_is_the_same_enter():
    splitter = KeySplitter()
    assert splitter.feed(b"+\r") == ["+", "enter"]
    assert splitter.feed(b"\n+\n") == ["+", "enter"]


@contextlib.contextmanager
def pipe(**options) -> Iterator[tuple[KeyReader, int]]:
    """A reader on a pipe's read end, and its write end (closed here unless the test closed it)."""
    read, write = os.pipe()
    reader = KeyReader(read, **options)
    try:
        yield reader, write
    finally:
        reader.close()
        os.close(read)
        with contextlib.suppress(OSError):
            os.close(write)


def test_keys_written_before_they_are_read_are_all_kept():
    with pipe() as (reader, write):
        for burst in ["++", "+++", RIGHT * 11, "]", ENTER]:  # as if typed while the wizard waited for robotd
            os.write(write, burst.encode())
        os.close(write)
        keys = []
        with pytest.raises(EOFError):
            while True:
                keys.append(reader.key())
    assert keys == ["+"] * 5 + ["right"] * 11 + ["]", "enter"]


def test_a_lone_escape_is_the_escape_key_once_the_input_is_quiet():
    with pipe() as (reader, write):
        os.write(write, b"\x1b")
        start = time.monotonic()
        assert reader.key() == "escape"
        assert time.monotonic() - start >= ESCAPE_WAIT_S


def test_the_rest_of_a_sequence_is_waited_for():
    with pipe(escape_wait_s=30) as (reader, write):
        os.write(write, b"\x1b[")
        threading.Timer(0.2, os.write, (write, b"C+")).start()
        assert [reader.key(), reader.key()] == ["right", "+"]


def test_interrupt_ends_a_waiting_key_and_every_later_one():
    with pipe() as (reader, write):
        threading.Timer(0.1, reader.interrupt).start()
        with pytest.raises(KeyboardInterrupt):
            reader.key()
        os.write(write, b"+")
        with pytest.raises(KeyboardInterrupt):
            reader.key()


def test_the_terminal_is_in_cbreak_for_the_session_loses_no_key_and_is_restored(monkeypatch):
    master, slave = os.openpty()
    monkeypatch.setattr("sys.stdin", SimpleNamespace(fileno=lambda: slave))
    before = termios.tcgetattr(slave)
    assert before[3] & termios.ICANON and before[3] & termios.ECHO
    os.write(master, b"+\n-")  # typed before the session starts: entering it must not flush them
    with pytest.raises(RuntimeError), ClickTerminal() as terminal:
        mode = termios.tcgetattr(slave)
        assert not mode[3] & (termios.ICANON | termios.ECHO) and mode[3] & termios.ISIG  # Ctrl-C stays a signal
        assert [terminal.key(), terminal.key(), terminal.key()] == ["+", "enter", "-"]
        os.write(master, b"\x04")
        with pytest.raises(EOFError):
            terminal.key()
        assert termios.tcgetattr(slave)[3] == mode[3]  # not re-entered per key
        raise RuntimeError
    assert termios.tcgetattr(slave) == before
    os.close(master)
    os.close(slave)


# --- the wizard over a slow link ---------------------------------------------------------------------------

REPLY_DELAY_S = 0.08


def slow_wizard(robotd, tmp_path) -> Wizard:
    cable = Cable(int(robotd.tcp_url.rsplit(":", 1)[1]), reply_delay_s=REPLY_DELAY_S)
    wizard = Wizard(robotd.registry(tmp_path, link=cable.url))
    wizard.child.timeout = 30
    wizard.expect("[1/8] Leg00Joint - ")
    wizard.expect("offset +0 us")
    return wizard


def test_keys_pasted_and_typed_ahead_over_a_slow_link_are_stored_exactly(robotd, tmp_path):
    wizard = slow_wizard(robotd, tmp_path)
    mode = termios.tcgetattr(wizard.child.child_fd)[3]  # the master shows the wizard's pty's mode
    assert not mode & (termios.ICANON | termios.ECHO)
    bursts = [  # each one write, sent while the wizard still waits for robotd's replies to the ones before
        "++",
        "+++",
        RIGHT * 11,
        "]]",
        "-" + ENTER,  # +20 +30 +110 +2 -10, then Enter: +152 us
        "y" + ENTER,  # direction kept, no limits
        "\x1b[1;5C\x1b[A\x1b-"
        + LEFT
        + "["
        + ENTER
        + "n"
        + ENTER,  # ctrl-right, up, Escape: none moves it; -21 us, flipped
        "]]]" + ENTER + "yy" + LEFT * 3 + ENTER + RIGHT * 2 + "]" + ENTER,  # +3 us, limits 30 us below and 21 above
        (ENTER + "y" + ENTER) * 5,  # the other hinges as they are
        "y",  # write it
    ]
    for burst in bursts:
        wizard.child.send(burst)
    assert wizard.exit() == 0, wizard.output
    unlimited = {"safe_min_us": -float("inf"), "safe_max_us": float("inf")}
    expected = {h: {"offset_us": 0.0, "direction": 1, **unlimited} for h in HINGES}
    expected["Leg00Joint"] = {"offset_us": 152.0, "direction": 1, **unlimited}
    expected["Leg01Joint"] = {"offset_us": -21.0, "direction": -1, **unlimited}
    expected["Leg10Joint"] = {"offset_us": 3.0, "direction": 1, "safe_min_us": 1506.0, "safe_max_us": 1557.0}
    assert dump(stored(robotd, tmp_path).calibration.servos) == expected


def test_ctrl_c_typed_during_a_pending_reply_quits_and_restores_the_terminal(robotd, tmp_path):
    wizard = slow_wizard(robotd, tmp_path)
    wizard.child.send("+" * 5 + "\x03")
    wizard.child.expect(pexpect.EOF)
    output = wizard.output
    mode = termios.tcgetattr(wizard.child.child_fd)[3]  # the wizard has exited; its pty is still open here
    assert mode & termios.ICANON and mode & termios.ECHO
    assert wizard.exit() == 1
    assert "calibration quit at Leg00Joint (hinge 1 of 8); nothing was written" in output
    assert not stored(robotd, tmp_path).calibrated
