"""Uniform random search: the baseline every learner should beat."""

from __future__ import annotations

import numpy as np

from .base import Learner


class RandomSearch(Learner):
    name = "random"

    def __init__(self, dim: int, seed: int, batch: int = 10) -> None:
        super().__init__(dim, seed)
        self.batch, self.asked = batch, 0

    @property
    def batch_size(self) -> int:
        return self.batch

    def ask(self) -> np.ndarray:
        points = np.random.default_rng([self.seed, self.asked]).random((self.batch, self.dim))
        self.asked += 1
        return points

    def tell(self, points: np.ndarray, values: np.ndarray) -> None:
        pass
