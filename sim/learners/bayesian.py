"""The paper's Bayesian optimisation (Table 3): a Matern 5/2 GP and the UCB acquisition.

50 Latin-hypercube samples first (one batch, evaluated in parallel), then one proposal per evaluation:
the maximiser of UCB(x) = mu(x) + alpha * sigma(x) over [0, 1]^D.

Acquisition maximisation. The original used DIRECT-L (NLopt); `optimizer="direct"` runs scipy's DIRECT-L.
The default, `optimizer="batched"`, exploits the acquisition's shape at these settings: with length scale
0.2 in 13-34 dimensions the GP is uninformative away from the data, so UCB is a plateau at about
mean + alpha there, and it rises above the plateau only a short distance from the best observations. Half
of `candidates` uniform points find the plateau; the other half are Gaussian steps around the best
observations, followed by `rounds - 1` batches of steps around the best of those with shrinking radii (one
GP prediction per batch); the best `local_starts` near the data are refined by L-BFGS-B on the UCB with its
analytic gradient (on the GP of the nearest `local_size` observations when there are more), and the best
point on the full GP is proposed.
`benchmarks/bo_overhead.py` compares the acquisition values both find.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import direct, minimize
from scipy.stats import qmc

from ...core.errors import SettingsError
from .base import Learner
from .gp import GaussianProcess


class BayesianOptimisation(Learner):
    name = "bo"

    def __init__(
        self,
        dim: int,
        seed: int,
        initial_samples: int = 50,  # Latin-hypercube points before the first proposal (Table 3)
        variance: float = 1.0,  # the Matern kernel's signal variance
        length_scale: float = 0.2,  # its length scale in [0, 1]^D (Table 3)
        noise: float = 0.001,  # the observations' noise variance
        alpha: float = 3.0,  # UCB's weight of sigma (Table 3)
        optimizer: str = "batched",  # or "direct", the original's DIRECT-L (above)
        candidates: int = 192,  # batched: points per round, half uniform, half steps
        rounds: int = 2,  # batched: rounds of steps, their radii shrinking
        local_starts: int = 3,  # batched: the best points refined by L-BFGS-B
        local_iterations: int = 15,  # L-BFGS-B's iterations per start
        local_size: int = 300,  # L-BFGS-B's GP: at most this many nearest observations
        direct_maxfun: int = 2000,  # direct: acquisition evaluations per proposal
    ) -> None:
        super().__init__(dim, seed)
        if optimizer not in ("batched", "direct"):
            raise SettingsError(f"bo: unknown optimizer {optimizer!r} (expected 'batched' or 'direct')")
        self.initial_samples, self.alpha, self.optimizer = initial_samples, alpha, optimizer
        self.candidates, self.rounds, self.direct_maxfun = candidates, rounds, direct_maxfun
        self.local_starts, self.local_iterations, self.local_size = local_starts, local_iterations, local_size
        self.gp = GaussianProcess(dim, variance, length_scale, noise)

    def _rng(self) -> np.random.Generator:
        """A generator per proposal, so that replaying history needs no proposals."""
        return np.random.default_rng([self.seed, self.gp.n])

    @property
    def batch_size(self) -> int:
        return self.initial_samples - self.gp.n if self.gp.n < self.initial_samples else 1

    def ask(self) -> np.ndarray:
        if self.gp.n < self.initial_samples:
            return qmc.LatinHypercube(d=self.dim, seed=np.random.default_rng([self.seed, 0])).random(
                self.initial_samples
            )[self.gp.n :]
        return self.maximise_acquisition()[None, :]

    def tell(self, points: np.ndarray, values: np.ndarray) -> None:
        for x, y in zip(points, values):
            self.gp.add(np.asarray(x, dtype=float), float(y))

    def replay(self, points: np.ndarray, values: np.ndarray) -> None:
        self.tell(points, values)

    def acquisition(self, points: np.ndarray) -> np.ndarray:
        mean, std = self.gp.predict(np.atleast_2d(points))
        return mean + self.alpha * std

    def maximise_acquisition(self) -> np.ndarray:
        if self.optimizer == "direct":
            result = direct(
                lambda x: -float(self.acquisition(x)[0]),
                [(0.0, 1.0)] * self.dim,
                locally_biased=True,
                maxfun=self.direct_maxfun,
                maxiter=500,
            )
            return np.clip(result.x, 0.0, 1.0)
        rng = self._rng()
        m = self.candidates
        # Far from the data UCB is a plateau at about mean + alpha: the best of uniform points finds it.
        uniform = rng.random((m - m // 2, self.dim))
        plateau = uniform[int(np.argmax(self.acquisition(uniform)))]
        # Near the best observations it can rise above the plateau: search there, in shrinking steps.
        seeds = self.gp.x[np.argsort(self.gp.y)[::-1][: max(1, m // 32)]]
        radii = np.exp(rng.uniform(np.log(0.01), np.log(0.3), (m // 2, 1)))
        near = np.clip(
            seeds[rng.integers(len(seeds), size=m // 2)] + radii * rng.standard_normal((m // 2, self.dim)), 0.0, 1.0
        )
        scores = self.acquisition(near)
        for round_ in range(1, self.rounds):
            top = near[np.argsort(scores)[::-1][: max(1, m // 16)]]
            steps = np.clip(
                top[rng.integers(len(top), size=m // 2)] + 0.1 / 3**round_ * rng.standard_normal((m // 2, self.dim)),
                0.0,
                1.0,
            )
            near, scores = np.vstack([near, steps]), np.concatenate([scores, self.acquisition(steps)])
        return self._refine(near[np.argsort(scores)[::-1][: self.local_starts]], plateau)

    def _refine(self, starts: np.ndarray, plateau: np.ndarray) -> np.ndarray:
        """L-BFGS-B on the UCB (analytic gradient) from the best candidates near the data. Beyond
        `local_size` observations the search runs on the GP of the nearest ones (cheap per step); the
        results and the best plateau point are scored on the full GP and the best is returned."""
        refined = [plateau]
        for start in starts:
            gp = self.gp if self.gp.n <= self.local_size else self.gp.subset(start, self.local_size)

            def negative_ucb(x: np.ndarray, gp=gp) -> tuple[float, np.ndarray]:
                mean, std, dmean, dstd = gp.predict_with_gradient(x)
                return -(mean + self.alpha * std), -(dmean + self.alpha * dstd)

            result = minimize(
                negative_ucb,
                start,
                jac=True,
                method="L-BFGS-B",
                bounds=[(0.0, 1.0)] * self.dim,
                options={"maxiter": self.local_iterations},
            )
            refined.append(np.clip(result.x, 0.0, 1.0))
        refined = np.array(refined)
        return refined[int(np.argmax(self.acquisition(refined)))]
