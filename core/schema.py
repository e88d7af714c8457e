"""One loader for every typed message and file: a frozen dataclass is the schema, `load` checks data against it.

A field's type says what its value must be: `bool` (never a number), `int` (never a bool), `float` (an int is
taken, a bool, NaN or infinity is not), `str`, `Path` (from a string), `Literal[...]`, `X | None`, `tuple[X, ...]`,
`list[X]`, `dict[str, X]`, another schema (a nested table), or `Any`. Its default is the one default there is;
`rule(expected, ok)` adds what a range or a pattern allows, in the words an error uses. A key the schema does not
know is refused, with a did-you-mean: a misspelt `duraton` must not start a 60-s trial with the default.
Every error is one line that names the source, the field's path, the value and what was expected
("robotd.toml: field 'link.baud': 'fast' is not an integer").

Hand-written rather than a library (msgspec, cattrs): core and the robot's Pi install numpy and PyYAML only,
and the rules here (a bool is never a number, finite floats, values quoted short) are the protocol's own.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal, TypeVar

from .errors import FileFormatError, RobotctlError

T = TypeVar("T")


class _Unbounded(float):
    """The hint of a `rule(..., finite=False)` field: any float, infinities and NaN included."""


_ALWAYS: Callable[[Any], object] = lambda value: True


def rule(
    expected: str,
    ok: Callable[[Any], object] = _ALWAYS,
    *,
    default: Any = dataclasses.MISSING,
    factory: Any = dataclasses.MISSING,
    finite: bool = True,
) -> Any:
    """A field whose value must also satisfy `ok`; `expected` says what that is ("seconds in (0, 3600]").
    `finite=False`: a float field that also takes infinities and NaN (an open limit, a time not yet known);
    `factory`: the default's factory (a mutable default)."""
    return dataclasses.field(
        default=default, default_factory=factory, metadata={"expected": expected, "ok": ok, "finite": finite}
    )


def load(schema: type[T], data: Any, source: str, error: type[Exception] = FileFormatError, path: str = "") -> T:
    """`data` (a dict from JSON or TOML) as an instance of `schema`, every field checked; else `error`."""
    if not isinstance(data, dict):
        raise error(f"{source}: {_named(path)}{shown(data)} is not {_expected_type(schema)}")
    known = {f.name: f for f in dataclasses.fields(schema) if f.init}  # type: ignore[arg-type]
    unknown = [key for key in data if key not in known]
    if unknown:
        raise error(
            f"{source}: unknown field {_join(path, str(unknown[0]))!r}: {_did_you_mean(unknown[0], known)}"
            f"the fields are {', '.join(known) or 'none'}"
        )
    hints = _hints(schema)  # type: ignore[arg-type]  # a class is hashable
    values = {}
    for name, f in known.items():
        key = _join(path, name)
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise error(f"{source}: field {key!r} is missing ({expected(f, hints[name])})")
            continue
        hint = hints[name] if f.metadata.get("finite", True) else _Unbounded
        value = _value(hint, data[name], source, error, key, f.metadata.get("expected"))
        if value is not None and not f.metadata.get("ok", _ALWAYS)(value):
            raise error(f"{source}: field {key!r}: {shown(data[name])} is not {expected(f, hints[name])}")
        values[name] = value
    try:
        return schema(**values)
    except RobotctlError as exc:  # the schema's own check of its fields together (`__post_init__`)
        raise error(f"{source}: {_named(path)}{exc}") from None


@typing.dataclass_transform(frozen_default=True, field_specifiers=(dataclasses.field, rule))
def schema(cls: type[T]) -> type[T]:
    """A frozen dataclass that `load` reads; declared so, type checkers know `rule` makes a field."""
    return dataclasses.dataclass(frozen=True)(cls)


@functools.cache
def _hints(schema: type) -> dict[str, Any]:
    """A schema's resolved field types, once per schema (a message is loaded at every tick of a trial)."""
    return typing.get_type_hints(schema)


def dump(instance: Any) -> Any:
    """A schema's instance as plain data for JSON or TOML (tuples as lists, paths as strings); `load`'s inverse."""
    if dataclasses.is_dataclass(instance) and not isinstance(instance, type):
        return {f.name: dump(getattr(instance, f.name)) for f in dataclasses.fields(instance) if f.init}
    if isinstance(instance, (list, tuple)):
        return [dump(v) for v in instance]
    if isinstance(instance, dict):
        return {k: dump(v) for k, v in instance.items()}
    return str(instance) if isinstance(instance, Path) else instance


def expected(f: dataclasses.Field[Any], hint: Any) -> str:
    """What a field's value must be, as an error says it."""
    return str(f.metadata.get("expected") or _expected_type(hint))


def _value(hint: Any, value: Any, source: str, error: type[Exception], key: str, words: str | None = None) -> Any:
    """`value` as of `hint`; `words`: what the field's rule says it must be, for the error of a wrong scalar."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for member in (a for a in args if a is not type(None)):
            if _accepts(member, value):
                return _value(member, value, source, error, key, words)
        raise error(f"{source}: field {key!r}: {shown(value)} is not {words or _expected_type(hint)}")
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise error(f"{source}: field {key!r}: {shown(value)} is not {words or _expected_type(hint)}")
        each = args if origin is tuple and args[-1] is not Ellipsis else (args[0],) * len(value)
        if len(each) != len(value):
            raise error(f"{source}: field {key!r}: {shown(value)} is not {words or _expected_type(hint)}")
        items = [_value(a, v, source, error, f"{key}[{i}]") for i, (a, v) in enumerate(zip(each, value))]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise error(f"{source}: field {key!r}: {shown(value)} is not {_expected_type(hint)}")
        names: tuple[str, ...] = typing.get_args(args[0]) if typing.get_origin(args[0]) is Literal else ()
        unknown = [k for k in value if names and k not in names]
        if unknown:  # keys that are names (a Literal): a misspelt one is refused like an unknown field
            raise error(
                f"{source}: unknown field {_join(key, str(unknown[0]))!r}: {_did_you_mean(unknown[0], names)}"
                f"the fields are {', '.join(names)}"
            )
        return {str(k): _value(args[1], v, source, error, _join(key, str(k))) for k, v in value.items()}
    if dataclasses.is_dataclass(hint):
        return load(hint, value, source, error, key)  # type: ignore[arg-type]
    if not _accepts(hint, value):
        raise error(f"{source}: field {key!r}: {shown(value)} is not {words or _expected_type(hint)}")
    if hint in (float, _Unbounded):
        return float(value)
    return Path(value) if hint is Path else value


def _accepts(hint: Any, value: Any) -> bool:
    """Whether a scalar (or, for a container or schema, its outer shape) is of `hint`."""
    origin = typing.get_origin(hint)
    if hint is Any:
        return True
    if origin is Literal:
        return any(value == a and type(value) is type(a) for a in typing.get_args(hint))
    if origin in (tuple, list):
        return isinstance(value, (list, tuple))
    if origin is dict or dataclasses.is_dataclass(hint):
        return isinstance(value, dict)
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if hint is _Unbounded:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint in (str, Path):
        return isinstance(value, str)
    return isinstance(value, hint)


def _expected_type(hint: Any) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        words = [_expected_type(a) for a in args if a is not type(None)]
        return " or ".join(words + (["null"] if type(None) in args else []))
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin is tuple and args[-1] is not Ellipsis:
        words = [_expected_type(a) for a in args]
        return f"a list of {len(args)} {_plural(words[0])}" if len(set(words)) == 1 else f"a list of {', '.join(words)}"
    if origin in (tuple, list):
        return f"a list of {_plural(_expected_type(args[0]))}"
    if origin is dict:
        return "a table" if args[1] is Any else f"a table of {_plural(_expected_type(args[1]))}"
    if dataclasses.is_dataclass(hint):
        return f"a table of {', '.join(f.name for f in dataclasses.fields(hint))}"
    names: dict[Any, str] = {
        bool: "true or false",
        int: "an integer",
        float: "a finite number",
        _Unbounded: "a number",
        str: "a string",
        Path: "a path",
        Any: "a value",
    }
    return names.get(hint) or str(getattr(hint, "__name__", hint))


def _plural(words: str) -> str:
    """ "an integer" -> "integers", "a list of 3 integers" -> "lists of 3 integers"."""
    if not words.startswith(("a ", "an ")):
        return words
    head, of, tail = words.split(" ", 1)[1].partition(" of ")
    return f"{head}s{of}{tail}"


def _did_you_mean(key: object, known: typing.Iterable[str]) -> str:
    close = difflib.get_close_matches(str(key), list(known), n=1)
    return f"did you mean {close[0]!r}? " if close else ""


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _named(path: str) -> str:
    return f"field {path!r}: " if path else ""


def shown(value: Any, limit: int = 60) -> str:
    """A value as an error quotes it: its repr, cut short (a request's value may be a quarter of a megabyte)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**limit:
        return f"an integer of about {int(value.bit_length() * math.log10(2)) + 1} digits"  # no repr of a huge one
    text = repr(value)
    return text if len(text) <= limit else f"{text[: limit - 5]}...{text[-2:]}"
