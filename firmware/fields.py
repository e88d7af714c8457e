"""Typed reads of robotd.toml tables, for the configuration and the servo backends alike: each error names
the file, the table, the key, the value and what was expected ("robotd.toml.driver.address: ...")."""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from typing import Any

from ..core.body import Body
from ..core.errors import ConfigError

MISSING = object()


def typed(table: dict, key: str, kinds: type | tuple[type, ...], where: str, default: Any = MISSING) -> Any:
    """`table[key]` if it is of `kinds` (a bool is never a number), else `default`; missing without a
    default, or of the wrong type, is a ConfigError naming `where` and the key."""
    if key not in table:
        if default is MISSING:
            raise ConfigError(f"{where}.{key}: missing")
        return default
    value = table[key]
    kinds = kinds if isinstance(kinds, tuple) else (kinds,)
    if isinstance(value, bool) and bool not in kinds or not isinstance(value, kinds):
        raise ConfigError(f"{where}.{key}: {value!r} is not {' or '.join(k.__name__ for k in kinds)}")
    return value


def outputs(table: dict, key: str, kinds: type | tuple[type, ...], body: Body, where: str) -> tuple:
    """One output (a channel or a pin) per hinge, in hinge order, none twice."""
    values = tuple(typed(table, key, list, where))
    hinges = [h.id for h in body.hinges]
    if len(values) != len(hinges):
        raise ConfigError(f"{where}.{key}: {len(values)} given, but body {body.name} has {len(hinges)} hinges ({', '.join(hinges)})")
    for value in values:
        typed({key: value}, key, kinds, where)
    if len(set(values)) != len(values):
        raise ConfigError(f"{where}.{key}: {list(values)} names an output twice")
    return values


PIN_FACTORIES = ("default", "mock")  # gpiozero's pins: the Pi's own, or MockFactory's for a robot without GPIO


def pin_factory(table: dict, where: str) -> str:
    """The `pin_factory` key of a table that drives gpiozero devices (the servos on GPIO, the status panel)."""
    factory = typed(table, "pin_factory", str, where, "default")
    if factory not in PIN_FACTORIES:
        raise ConfigError(f"{where}.pin_factory: {factory!r} is not one of {', '.join(PIN_FACTORIES)}")
    return factory


@contextlib.contextmanager
def opening_pins(where: str) -> Iterator[None]:
    """gpiozero devices opened for table `where`: a machine without GPIO (no pin factory loads) or a pin it does
    not have is a one-line ConfigError that names the fix, not gpiozero's traceback (nor its warnings about each
    pin library it tried; they are passed on when a factory did load)."""
    from gpiozero.exc import BadPinFactory, PinError

    try:
        with warnings.catch_warnings(record=True) as tried:
            warnings.simplefilter("always")
            yield
    except BadPinFactory:
        raise ConfigError(f"{where}: this machine has no GPIO (gpiozero loads no pin factory); run robotd on the "
                          f"robot's Pi, or set {where}.pin_factory = \"mock\" for a dry run") from None
    except PinError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    for warning in tried:
        warnings.warn_explicit(warning.message, warning.category, warning.filename, warning.lineno)
