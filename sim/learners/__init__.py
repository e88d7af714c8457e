"""Learners over the unit cube of a body's weight vector (see `base`), by name."""

from __future__ import annotations

import inspect
import types
import typing

from ...core.errors import SettingsError
from ...core.files import suggestions
from ...core.topology import Topology
from .base import Learner

LEARNERS = ("bo", "turbo", "kin", "hyperneat", "cmaes", "random")
MULTI_DIRECTION = (
    "turbo",
    "kin",
)  # learners told each point's outcome (`Learner.told_outcomes`), which scores every direction
DATA_FILES = {
    "hyperneat": ("neat_config.ini",),
    "kin": ("kin_gaits.json",),
}  # files of this package a learner reads: part of its code for a run's identity
_NOT_SETTINGS = ("self", "dim", "seed", "coordinates", "directions", "prior")  # what make_learner passes itself


def learner_class(name: str) -> type[Learner]:
    """The learner's class, imported when asked for (each pulls in its own library)."""
    if name == "bo":
        from .bayesian import BayesianOptimisation

        return BayesianOptimisation
    if name == "turbo":
        from .turbo import TrustRegionBO

        return TrustRegionBO
    if name == "kin":
        from .kin import Kin

        return Kin
    if name == "hyperneat":
        from .hyperneat import HyperNeat

        return HyperNeat
    if name == "cmaes":
        from .cmaes import CmaEs

        return CmaEs
    if name == "random":
        from .random_search import RandomSearch

        return RandomSearch
    raise SettingsError(f"unknown learner {name!r} (expected one of: {', '.join(LEARNERS)})")


def settings_of(name: str) -> dict[str, tuple[object, object]]:
    """The learner's settings: name -> (type, default), from its constructor's signature."""
    cls = learner_class(name)
    hints = typing.get_type_hints(cls.__init__)
    return {
        p.name: (hints[p.name], p.default)
        for p in inspect.signature(cls.__init__).parameters.values()
        if p.name not in _NOT_SETTINGS
    }


def check_settings(name: str, settings: dict) -> None:
    """Refuse a setting the learner does not have, or a value of the wrong type, naming what it has: before a
    run starts, not 50 evaluations in."""
    known = settings_of(name)
    listing = ", ".join(f"{n}={d!r} ({_type_name(t)})" for n, (t, d) in known.items())
    for key, value in settings.items():
        if key not in known:
            raise SettingsError(f"{name}: no setting {key!r} ({suggestions([key], known)}its settings are {listing})")
        kind = known[key][0]
        if not _is_instance(value, kind):
            raise SettingsError(
                f"{name}: setting {key}={value!r} is not {_type_name(kind)}; its settings are {listing}"
            )


def _is_instance(value: object, kind: object) -> bool:
    if isinstance(kind, types.UnionType):
        return any(_is_instance(value, k) for k in typing.get_args(kind))
    if kind is type(None):
        return value is None
    if isinstance(value, bool):
        return kind is bool
    if kind is float:
        return isinstance(value, (int, float))
    return isinstance(value, kind)


def _type_name(kind: object) -> str:
    if isinstance(kind, types.UnionType):
        return " or ".join(_type_name(k) for k in typing.get_args(kind))
    return "None" if kind is type(None) else getattr(kind, "__name__", str(kind))


def make_learner(
    name: str, topology: Topology, seed: int, directions: tuple[float, ...] = (0.0,), **settings
) -> Learner:
    """A learner for `topology`'s weights toward `directions` (several: only `MULTI_DIRECTION` learners, which
    score each outcome for each direction themselves); `settings` override the learner's defaults."""
    check_settings(name, settings)
    cls, dim = learner_class(name), topology.n_weights
    if name == "kin":
        from .kin import kin_design

        prior = kin_design(topology, settings.get("initial_samples", settings_of(name)["initial_samples"][1]))
        return cls(dim, seed, directions=tuple(directions), prior=prior, **settings)
    if name in MULTI_DIRECTION:
        return cls(dim, seed, directions=tuple(directions), **settings)
    if len(directions) > 1:
        raise SettingsError(
            f"{name} learns one direction at a time; several directions at once: {', '.join(MULTI_DIRECTION)}"
        )
    if name == "hyperneat":
        return cls(dim, seed, topology.weight_coordinates(), **settings)
    return cls(dim, seed, **settings)
