"""CMA-ES baseline (the `cma` package) over the unit cube, one generation per batch."""

from __future__ import annotations

import cma
import numpy as np

from .base import GlobalRandomState, Learner


class CmaEs(Learner):
    name = "cmaes"

    def __init__(self, dim: int, seed: int, sigma0: float = 0.25, popsize: int | None = None) -> None:
        super().__init__(dim, seed)
        options = {"bounds": [0.0, 1.0], "seed": seed + 1, "verbose": -9, "verb_log": 0, "verb_disp": 0}
        if popsize:
            options["popsize"] = popsize
        self.random = GlobalRandomState(seed)
        with self.random.active():
            self.strategy = cma.CMAEvolutionStrategy(np.full(dim, 0.5), sigma0, options)
        self._asked: list[np.ndarray] | None = None

    @property
    def batch_size(self) -> int:
        return self.strategy.popsize

    def ask(self) -> np.ndarray:
        with self.random.active():
            self._asked = self.strategy.ask()
        return np.array(self._asked)

    def tell(self, points: np.ndarray, values: np.ndarray) -> None:
        with self.random.active():
            self.strategy.tell(self._asked, [-float(v) for v in values])  # cma minimises
