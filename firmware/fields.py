"""What the servo backends share beyond their schemas: their table loaded with one output per hinge, and
gpiozero's pins opened with errors that name the table and the fix."""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from typing import Any, TypeVar

from ..core.body import Body
from ..core.errors import ConfigError
from ..core.schema import load

T = TypeVar("T")


def driver_config(schema: type[T], table: dict[str, Any], body: Body, source: str, outputs: str) -> T:
    """A `[driver]` table as its backend's schema: one output per hinge (the field `outputs`), and the file kept
    (`source`) for the errors of opening the bank."""
    config = load(schema, table, source, ConfigError, "driver")
    check_outputs(getattr(config, outputs), body, source, f"driver.{outputs}")
    object.__setattr__(config, "source", source)
    return config


def check_outputs(values: tuple[Any, ...], body: Body, source: str, key: str) -> None:
    """One output (a channel or a pin) per hinge, in hinge order, none twice."""
    hinges = [h.id for h in body.hinges]
    if len(values) != len(hinges):
        raise ConfigError(
            f"{source}: field {key!r}: {len(values)} given, but body {body.name} has {len(hinges)} hinges "
            f"({', '.join(hinges)})"
        )
    if len(set(values)) != len(values):
        raise ConfigError(f"{source}: field {key!r}: {list(values)} names an output twice")


@contextlib.contextmanager
def opening_pins(source: str, table: str) -> Iterator[None]:
    """gpiozero devices opened for `table` of robotd.toml (`source`): a machine without GPIO (no pin factory
    loads) or a pin it does not have is a one-line ConfigError that names the fix, not gpiozero's traceback (nor
    its warnings about each pin library it tried; they are passed on when a factory did load)."""
    from gpiozero.exc import BadPinFactory, PinError

    try:
        with warnings.catch_warnings(record=True) as tried:
            warnings.simplefilter("always")
            yield
    except BadPinFactory:
        raise ConfigError(
            f"{source}: field '{table}': this machine has no GPIO (gpiozero loads no pin factory); run robotd on "
            f'the robot\'s Pi, or set {table}.pin_factory = "mock" for a dry run'
        ) from None
    except PinError as exc:
        raise ConfigError(f"{source}: field '{table}': {exc}") from None
    for warning in tried:
        warnings.warn_explicit(warning.message, warning.category, warning.filename, warning.lineno)
