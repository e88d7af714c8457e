"""Learners over the unit cube of a body's weight vector (see `base`), by name."""

from __future__ import annotations

from ...core.errors import SettingsError
from ...core.topology import Topology
from .base import Learner

LEARNERS = ("bo", "hyperneat", "cmaes", "random")


def make_learner(name: str, topology: Topology, seed: int, **settings) -> Learner:
    """A learner for `topology`'s weights; `settings` override the learner's defaults (paper settings)."""
    dim = topology.n_weights
    if name == "bo":
        from .bayesian import BayesianOptimisation

        return BayesianOptimisation(dim, seed, **settings)
    if name == "hyperneat":
        from .hyperneat import HyperNeat

        return HyperNeat(dim, seed, topology.weight_coordinates(), **settings)
    if name == "cmaes":
        from .cmaes import CmaEs

        return CmaEs(dim, seed, **settings)
    if name == "random":
        from .random_search import RandomSearch

        return RandomSearch(dim, seed, **settings)
    raise SettingsError(f"unknown learner {name!r} (expected one of: {', '.join(LEARNERS)})")
