"""The learner interface: ask/tell over the unit cube of a body's weight vector.

A learner proposes batches of points in [0, 1]^D (`ask`); each point maps to CPG weights as
w = (2 s - 1) * 1.5 (`to_weights`). The points of one batch can be evaluated in parallel; `tell` gets their
fitnesses in the same order, or (`told_outcomes`) their outcomes, from which it scores them itself. A learner
is a deterministic function of its seed and the history of told values, so a run is resumed by replaying
the stored evaluations through a fresh learner.
"""

from __future__ import annotations

import random
import threading
from abc import ABC, abstractmethod
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np

from ...core.controller import MAX_WEIGHT
from ...core.errors import ReplayMismatch, SettingsError

OUTCOME = (
    "ahead",
    "left",
    "path_length",
)  # an evaluation's displacement in the start heading's frame and path length (m)


def to_weights(points: np.ndarray) -> np.ndarray:
    return (2.0 * np.asarray(points) - 1.0) * MAX_WEIGHT


class Learner(ABC):
    name: str
    told_outcomes = False  # told each point's OUTCOME instead of its fitness: it can learn several directions at once

    def __init__(self, dim: int, seed: int) -> None:
        if seed < 0:
            raise SettingsError(f"a learner's seed must be a non-negative integer, got {seed}")
        self.dim, self.seed = dim, seed

    @property
    @abstractmethod
    def batch_size(self) -> int:
        """How many points the next `ask` returns."""

    @abstractmethod
    def ask(self) -> np.ndarray:
        """The next batch of points to evaluate, shape (k, dim)."""

    @abstractmethod
    def tell(self, points: np.ndarray, values: np.ndarray) -> None:
        """Fitnesses (higher is better), or outcomes (one OUTCOME row each), of a batch returned by `ask`."""

    def replay(self, points: np.ndarray, values: np.ndarray) -> None:
        """Feed back a stored batch; learners whose `ask` is expensive may skip it when replaying."""
        proposed = self.ask()
        if proposed.shape != points.shape or not np.allclose(proposed, points, rtol=0, atol=1e-12):
            raise ReplayMismatch(f"{self.name}: stored points differ from what seed {self.seed} proposes")
        self.tell(points, values)


_GLOBAL_RNG_LOCK = threading.Lock()


class GlobalRandomState:
    """Private state for libraries that draw from the global `random` and `numpy.random` generators
    (neat-python, cma): swapped in around each call, under a lock, so concurrent runs stay deterministic."""

    def __init__(self, seed: int) -> None:
        with _GLOBAL_RNG_LOCK:
            saved = random.getstate(), np.random.get_state()
            random.seed(seed)
            np.random.seed(seed % 2**32)
            self._state = random.getstate(), np.random.get_state()
            random.setstate(saved[0])
            np.random.set_state(saved[1])

    @contextmanager
    def active(self) -> Iterator[None]:
        with _GLOBAL_RNG_LOCK:
            saved = random.getstate(), np.random.get_state()
            random.setstate(self._state[0])
            np.random.set_state(self._state[1])
            try:
                yield
            finally:
                self._state = random.getstate(), np.random.get_state()
                random.setstate(saved[0])
                np.random.set_state(saved[1])
