"""Files: atomic writes (a kill -9 or a power loss at any instant leaves the old or the new file, never a
mix), TOML reads whose errors name the file, and the check that refuses keys a file format does not know.

The new content goes to a temporary file in the same directory, is flushed and fsynced, renamed over the
old name (atomic on POSIX), and the directory is fsynced so the rename itself survives a power loss.
"""

from __future__ import annotations

import difflib
import os
import tempfile
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from .errors import FileFormatError


def write_atomic(path: str | Path, data: bytes) -> None:
    path = Path(path)
    fd, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Temporary files left by an interrupted write (they never replaced anything): safe to delete."""
    stale = sorted(Path(folder).glob(".*.tmp"))
    for path in stale:
        path.unlink()
    return stale


def read_text(path: str | Path, error: type[FileFormatError], what: str) -> str:
    """A text file's contents; an unreadable file raises `error` naming the file and why."""
    try:
        return Path(path).read_text()
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror}") from None


def read_toml(path: str | Path, error: type[FileFormatError], what: str) -> dict[str, Any]:
    """A TOML file's tables; an unreadable or malformed file raises `error` naming the file and the problem."""
    try:
        return tomllib.loads(read_text(path, error, what))
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None


def suggestions(unknown: Iterable[str], known: Iterable[str]) -> str:
    """A "did you mean 'x' for 'y'? " hint for each unknown key close to a known one: a misspelling names its fix."""
    known = list(known)
    close = [(key, difflib.get_close_matches(str(key), known, n=1)) for key in unknown]
    return "".join(f"did you mean {match[0]!r} for {key!r}? " for key, match in close if match)


def refuse_unknown_keys(
    table: dict[str, Any], known: Iterable[str], where: str, error: type[FileFormatError] = FileFormatError
) -> None:
    """Raise `error` for the first key of `table` that is not `known`: a misspelled key must not be dropped
    without a word. `where` names the file and the table ("arena.toml [robot_marker]")."""
    known = list(known)
    for key in table:
        if key not in known:
            close = difflib.get_close_matches(str(key), known, n=1)
            hint = f"did you mean {close[0]!r}?" if close else f"expected one of: {', '.join(known) or 'none'}"
            raise error(f"{where}: unknown key {key!r} ({hint})")
