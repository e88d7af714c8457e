"""Trust-region Bayesian optimisation (after TuRBO-1, Eriksson et al. 2019), for one or several directions.

Why not the paper's BO: with a fixed length scale of 0.2 in 13-34 dimensions its GP is close to
uninformative, so it searches almost at random until it has hundreds of points. Here:

- a small initial design (`initial_samples` Latin-hypercube points), shared by every direction;
- per direction, a GP with one length scale per dimension, its hyperparameters fitted by marginal likelihood
  (scikit-learn's GaussianProcessRegressor, from the same starting values every time, so that a run can be
  replayed from its stored values alone), on the `local_size` observations nearest the trust region's centre;
- per direction, a trust region: a box around that direction's best point, its sides the fitted length scales
  scaled to a mean of `length`; `success_tolerance` improvements in a row double it, `failure_tolerance`
  proposals without one halve it, and below `length_min` it restarts (a fresh design for that direction);
- the proposal: the candidate with the highest expected improvement among `candidates` points of the box,
  each the centre with a random subset of about 20 coordinates moved (TuRBO's perturbation mask).

Several directions at once: every evaluation's trajectory is scored for every direction (`tell` gets one
column per direction) and every direction's GP sees every evaluation; the directions take turns proposing.
A point proposed for one direction that is good for another moves that direction's centre too.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize
from scipy.stats import norm, qmc

from ...core.errors import SettingsError
from .base import Learner


@dataclass
class _Region:
    """One direction's trust region."""

    length: float
    successes: int = 0
    failures: int = 0
    starts: list[int] = field(default_factory=list)  # where each restart began: earlier points are not in its GP
    design: np.ndarray | None = None  # a restart's design points still to propose


class TrustRegionBO(Learner):
    name = "turbo"

    def __init__(
        self,
        dim: int,
        seed: int,
        tasks: int = 1,
        initial_samples: int = 10,
        length: float = 0.8,
        length_min: float = 0.5**7,
        length_max: float = 1.6,
        success_tolerance: int = 3,
        failure_tolerance: int = 0,
        candidates: int = 1024,
        local_size: int = 120,
        fit_iterations: int = 40,
        refit_every: int = 5,
    ) -> None:
        super().__init__(dim, seed)
        if tasks < 1 or initial_samples < 2 or candidates < 1 or local_size < 2:
            raise SettingsError(f"turbo: tasks >= 1, initial_samples >= 2, candidates >= 1 and local_size >= 2 "
                                f"(got {tasks}, {initial_samples}, {candidates}, {local_size})")
        self.tasks, self.initial_samples, self.candidates = tasks, initial_samples, candidates
        self.length_init, self.length_min, self.length_max = length, length_min, length_max
        self.success_tolerance = success_tolerance
        self.failure_tolerance = failure_tolerance or max(4, dim)  # TuRBO-1's for one point per proposal
        self.local_size, self.fit_iterations, self.refit_every = local_size, fit_iterations, refit_every
        self._fits: dict[int, dict[int, np.ndarray]] = {}  # task -> {observations fitted on: kernel parameters}
        self.x = np.empty((0, dim))
        self.y = np.empty((0, tasks))
        self.regions = [_Region(length) for _ in range(tasks)]
        self.turn = 0  # the direction whose proposal is next

    @property
    def batch_size(self) -> int:
        n = len(self.x)
        if n < self.initial_samples:
            return self.initial_samples - n
        return 1

    def _design(self, size: int, *key: int) -> np.ndarray:
        return qmc.LatinHypercube(d=self.dim, seed=np.random.default_rng([self.seed, *key])).random(size)

    def ask(self) -> np.ndarray:
        n = len(self.x)
        if n < self.initial_samples:
            return self._design(self.initial_samples, 0)[n:]
        region = self.regions[self.turn]
        if region.design is not None:
            return region.design[:1]
        return self._propose(self.turn)[None, :]

    def tell(self, points: np.ndarray, values: np.ndarray) -> None:
        values = np.asarray(values, dtype=float).reshape(len(points), self.tasks)
        for point, value in zip(np.asarray(points, dtype=float), values):
            designing = len(self.x) < self.initial_samples
            since = self.regions[self.turn].starts[-1] if self.regions[self.turn].starts else 0
            best = self.y[since:, self.turn].max() if len(self.y) > since else -math.inf  # since the region's restart
            self.x = np.vstack([self.x, point])
            self.y = np.vstack([self.y, value])
            if not designing:
                self._update(self.turn, value[self.turn], best)
                self.turn = (self.turn + 1) % self.tasks

    def replay(self, points: np.ndarray, values: np.ndarray) -> None:
        """Every decision is a function of the told values alone: replaying needs no proposals."""
        self.tell(points, values)

    def _update(self, task: int, value: float, best: float) -> None:
        region = self.regions[task]
        if region.design is not None:  # a restart's design: proposed, not judged
            region.design = region.design[1:] if len(region.design) > 1 else None
            return
        if value > best + 1e-3 * abs(best):
            region.successes, region.failures = region.successes + 1, 0
        else:
            region.successes, region.failures = 0, region.failures + 1
        if region.successes == self.success_tolerance:
            region.length, region.successes = min(2.0 * region.length, self.length_max), 0
        elif region.failures == self.failure_tolerance:
            region.length, region.failures = region.length / 2.0, 0
        if region.length < self.length_min:
            region.starts.append(len(self.x))
            region.length, region.successes, region.failures = self.length_init, 0, 0
            region.design = self._design(self.initial_samples, 1 + task, len(region.starts))

    def _local(self, task: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Of the first `n` observations, those since the task's last restart before n (all, when fewer than
        two), at most `local_size` nearest their best; and that best point (the trust region's centre)."""
        since = max([s for s in self.regions[task].starts if n - s >= 2], default=0)
        x, y = self.x[since:n], self.y[since:n, task]
        centre = x[int(np.argmax(y))]
        if len(x) > self.local_size:
            nearest = np.sort(np.argsort(np.sum((x - centre) ** 2, axis=1))[: self.local_size])
            x, y = x[nearest], y[nearest]
        return x, y, centre

    def _hyperparameters(self, task: int) -> np.ndarray:
        """The kernel's parameters, fitted on the data of every `refit_every`-th proposal of the task (from the
        same starting values: they follow from the stored values alone, so a replay needs no proposals) and
        kept in between."""
        proposals = (len(self.x) - self.initial_samples) // self.tasks
        n = self.initial_samples + (proposals - proposals % self.refit_every) * self.tasks
        if n not in self._fits.setdefault(task, {}):
            self._fits[task] = {n: _LocalGP.fit(*self._local(task, n)[:2], self.fit_iterations)}
        return self._fits[task][n]

    def _propose(self, task: int) -> np.ndarray:
        region = self.regions[task]
        x, y, centre = self._local(task, len(self.x))
        gp = _LocalGP(x, y, self._hyperparameters(task))
        weights = gp.length_scales / np.exp(np.mean(np.log(gp.length_scales)))
        low = np.clip(centre - weights * region.length / 2.0, 0.0, 1.0)
        high = np.clip(centre + weights * region.length / 2.0, 0.0, 1.0)
        rng = np.random.default_rng([self.seed, len(self.x), task])
        box = low + (high - low) * qmc.Sobol(d=self.dim, scramble=True, seed=rng).random(self.candidates)
        mask = rng.random((self.candidates, self.dim)) <= min(20.0 / self.dim, 1.0)
        mask[np.arange(self.candidates), rng.integers(self.dim, size=self.candidates)] = True  # at least one moves
        candidates = np.where(mask, box, centre)
        mean, std = gp.predict(candidates)
        gain = mean - y.max()
        z = gain / np.maximum(std, 1e-12)
        return candidates[int(np.argmax(gain * norm.cdf(z) + std * norm.pdf(z)))]  # expected improvement


class _LocalGP:
    """A Matern 5/2 GP with one length scale per dimension, a signal and a noise variance, on standardised
    values (scikit-learn). `fit` finds the parameters by marginal likelihood, always from the same starting
    values; the GP itself is conditioned on its data with parameters given."""

    def __init__(self, x: np.ndarray, y: np.ndarray, theta: np.ndarray) -> None:
        from sklearn.gaussian_process import GaussianProcessRegressor

        self.model = GaussianProcessRegressor(_kernel(x.shape[1]).clone_with_theta(theta), optimizer=None, normalize_y=True)
        self.model.fit(x, y)
        self.length_scales = np.atleast_1d(self.model.kernel_.k1.k2.length_scale).astype(float)

    @staticmethod
    def fit(x: np.ndarray, y: np.ndarray, iterations: int) -> np.ndarray:
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.gaussian_process import GaussianProcessRegressor

        def optimise(objective, theta, bounds):
            result = minimize(objective, theta, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": iterations})
            return result.x, result.fun

        model = GaussianProcessRegressor(_kernel(x.shape[1]), optimizer=optimise, normalize_y=True)
        with warnings.catch_warnings():  # a length scale at its bound is expected (an irrelevant weight), not news
            warnings.simplefilter("ignore", ConvergenceWarning)
            model.fit(x, y)
        return model.kernel_.theta

    def predict(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.model.predict(points, return_std=True)


def _kernel(dim: int):
    """The kernel and its parameters' starting values and bounds (TuRBO's bounds)."""
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

    return ConstantKernel(1.0, (0.05, 20.0)) * Matern(np.full(dim, 0.5), (0.005, 2.0), nu=2.5) + WhiteKernel(0.005, (5e-4, 0.2))
