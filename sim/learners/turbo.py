"""Trust-region Bayesian optimisation of the trial's outcome (after TuRBO-1, Eriksson et al. 2019, and BO of
composite functions, Astudillo and Frazier 2019), for one or several directions.

Why not the paper's BO: with a fixed length scale of 0.2 in 13-34 dimensions its GP is close to
uninformative, so it searches almost at random until it has hundreds of points. And a GP of the fitness
itself models a function made of an angle, an absolute value and a ratio. Here:

- the learner is told each trial's outcome, not its fitness: the displacement in the start heading's frame
  (ahead, left) and the path length, all that the fitness for any direction depends on. It models the three
  with one GP (one kernel, each quantity standardised) and scores the GP's samples with the fitness's own
  formula (`core.fitness.displacement_fitness`), so a gait that walks well but in another direction is known
  for what it is, and every direction is scored from the same model;
- a small initial design (`initial_samples` Latin-hypercube points), shared by every direction;
- the GP has one length scale per dimension, its hyperparameters fitted by marginal likelihood
  (scikit-learn's GaussianProcessRegressor, from the same starting values every time, so that a run can be
  replayed from its stored outcomes alone), on the `local_size` observations nearest the trust region's centre;
- per direction, a trust region: a box around that direction's best point, its sides the fitted length scales
  scaled to a mean of `length`; `success_tolerance` improvements in a row double it, `failure_tolerance`
  proposals without one halve it, and below `length_min` it restarts (a fresh design for that direction);
- the proposal: the candidate with the highest expected improvement of the fitness (a Monte-Carlo mean over
  `samples` draws of the GP's three outputs) among `candidates` points of the box, each the centre with a random
  subset of about 20 coordinates moved (TuRBO's perturbation mask).

Several directions at once: every direction scores every evaluation and has its own trust region; the
directions take turns proposing. A point proposed for one direction that is good for another moves that
direction's centre too. With fewer directions than `regions`, companions join them (the first direction
+-20, +-40, ... degrees): their regions explore gaits a small turn away from the one asked for, and any of
their points that is good for it counts (docs/learning.md has what was measured).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize
from scipy.stats import qmc

from ...core.errors import SettingsError
from ...core.fitness import displacement_fitness
from .base import OUTCOME, Learner


@dataclass
class _Region:
    """One direction's trust region."""

    length: float
    successes: int = 0
    failures: int = 0
    starts: list[int] = field(default_factory=list)  # where each restart began: earlier points are not in its GPs
    design: np.ndarray | None = None  # a restart's design points still to propose


class TrustRegionBO(Learner):
    name = "turbo"
    told_outcomes = True

    def __init__(
        self,
        dim: int,
        seed: int,
        directions: tuple[float, ...] = (0.0,),  # degrees: the targets learned together
        regions: int = 5,  # trust regions: the directions, and companions up to this many
        initial_samples: int = 10,  # the shared Latin-hypercube design
        length: float = 0.8,  # a region's mean side, at its start
        length_min: float = 0.5**7,  # below it the region restarts
        length_max: float = 1.6,  # it grows to at most this
        success_tolerance: int = 3,  # improvements in a row that double a region
        failure_tolerance: int = 0,  # proposals without one that halve it (0: max(4, dim))
        candidates: int = 1024,  # points of the box scored per proposal
        samples: int = 128,  # GP draws of the expected improvement
        local_size: int = 120,  # the GP's observations: those nearest the centre
        fit_iterations: int = 40,  # marginal-likelihood optimiser iterations
        refit_every: int = 10,  # new observations before the hyperparameters are fitted again
        prior: np.ndarray | None = None,  # unit-cube points the initial design starts with (`kin`)
    ) -> None:
        super().__init__(dim, seed)
        if (
            not directions
            or not 1 <= regions <= 18
            or initial_samples < 2
            or candidates < 1
            or samples < 1
            or local_size < 2
        ):
            raise SettingsError(
                "turbo: one direction or more, 1 <= regions <= 18, initial_samples >= 2, candidates and samples "
                f">= 1, local_size >= 2 (got {len(directions)}, {regions}, {initial_samples}, {candidates}, "
                f"{samples}, {local_size})"
            )
        self.directions = _with_companions(tuple(directions), regions)
        self.targets = [math.radians(d) for d in self.directions]
        self.tasks, self.initial_samples, self.candidates, self.samples = (
            len(self.directions),
            initial_samples,
            candidates,
            samples,
        )
        self.length_init, self.length_min, self.length_max = length, length_min, length_max
        self.success_tolerance = success_tolerance
        self.failure_tolerance = failure_tolerance or max(4, dim)  # TuRBO-1's for one point per proposal
        self.local_size, self.fit_iterations, self.refit_every = local_size, fit_iterations, refit_every
        self._fits: dict[int, tuple[int, np.ndarray]] = {}  # task -> (observations fitted on, kernel parameters)
        self._x, self._outcomes, self._y = np.empty((64, dim)), np.empty((64, len(OUTCOME))), np.empty((64, self.tasks))
        self.n = 0
        self.prior = np.empty((0, dim)) if prior is None else np.asarray(prior, dtype=float)[:initial_samples]
        self.regions = [_Region(length) for _ in self.directions]
        self.turn = 0  # the direction whose proposal is next

    @property
    def x(self) -> np.ndarray:
        return self._x[: self.n]

    @property
    def y(self) -> np.ndarray:
        """Every direction's fitness of every point, (n, tasks): the directions asked for, then the companions."""
        return self._y[: self.n]

    @property
    def batch_size(self) -> int:
        return self.initial_samples - self.n if self.n < self.initial_samples else 1

    def _design(self, size: int, *key: int) -> np.ndarray:
        return qmc.LatinHypercube(d=self.dim, seed=np.random.default_rng([self.seed, *key])).random(size)

    def ask(self) -> np.ndarray:
        if self.n < self.initial_samples:
            rest = self.initial_samples - len(self.prior)
            return np.vstack([self.prior, self._design(rest, 0)] if rest else [self.prior])[self.n :]
        region = self.regions[self.turn]
        if region.design is not None:
            return region.design[:1]
        return self._propose(self.turn)[None, :]

    def tell(self, points: np.ndarray, outcomes: np.ndarray) -> None:
        """`outcomes`: one row of `OUTCOME` per point."""
        outcomes = np.asarray(outcomes, dtype=float).reshape(len(points), len(OUTCOME))
        for point, outcome in zip(np.asarray(points, dtype=float), outcomes):
            designing = self.n < self.initial_samples
            since = self.regions[self.turn].starts[-1] if self.regions[self.turn].starts else 0
            best = self.y[since:, self.turn].max() if self.n > since else -math.inf  # since the region's restart
            self._append(point, outcome)
            if not designing:
                self._update(self.turn, self.y[-1, self.turn], best)
                self.turn = (self.turn + 1) % self.tasks

    def replay(self, points: np.ndarray, outcomes: np.ndarray) -> None:
        """Every decision is a function of the told outcomes alone: replaying needs no proposals."""
        self.tell(points, outcomes)

    def _append(self, point: np.ndarray, outcome: np.ndarray) -> None:
        if self.n == len(self._x):
            self._x, self._outcomes, self._y = (
                np.concatenate([a, np.empty_like(a)]) for a in (self._x, self._outcomes, self._y)
            )
        self._x[self.n], self._outcomes[self.n] = point, outcome
        self._y[self.n] = [displacement_fitness(outcome[:2], outcome[2], target)[0] for target in self.targets]
        self.n += 1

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
            region.starts.append(self.n)
            region.length, region.successes, region.failures = self.length_init, 0, 0
            region.design = self._design(self.initial_samples, 1 + task, len(region.starts))

    def _local(self, task: int, n: int) -> tuple[np.ndarray, int]:
        """Of the first `n` observations, the indices of those since the task's last restart before n (all, when
        fewer than two), at most `local_size` nearest their best; and that best (the trust region's centre)."""
        since = max([s for s in self.regions[task].starts if n - s >= 2], default=0)
        local = np.arange(since, n)
        centre = since + int(np.argmax(self._y[since:n, task]))
        if len(local) > self.local_size:
            local = (
                np.sort(np.argsort(np.sum((self._x[local] - self._x[centre]) ** 2, axis=1))[: self.local_size]) + since
            )
        return local, centre

    def _gp(self, task: int, local: np.ndarray) -> _LocalGP:
        """The outcomes' GP on `local`, its parameters fitted on the data of every `refit_every`-th proposal of
        the task (from the same starting values: they follow from the stored outcomes alone, so a replay needs
        no proposals) and kept in between."""
        proposals = (self.n - self.initial_samples) // self.tasks
        n = self.initial_samples + (proposals - proposals % self.refit_every) * self.tasks
        if self._fits.get(task, (None,))[0] != n:
            fitted = self._local(task, n)[0]
            gp = _LocalGP(self._x[fitted], self._outcomes[fitted], iterations=self.fit_iterations)
            self._fits[task] = (n, gp.theta)
            if n == self.n:  # fitted on what it is asked about: no second factorisation
                return gp
        return _LocalGP(self._x[local], self._outcomes[local], self._fits[task][1])

    def _propose(self, task: int) -> np.ndarray:
        region = self.regions[task]
        local, centre_index = self._local(task, self.n)
        centre = self._x[centre_index]
        gp = self._gp(task, local)
        weights = gp.length_scales / np.exp(np.mean(np.log(gp.length_scales)))
        low = np.clip(centre - weights * region.length / 2.0, 0.0, 1.0)
        high = np.clip(centre + weights * region.length / 2.0, 0.0, 1.0)
        rng = np.random.default_rng([self.seed, self.n, task])
        box = low + (high - low) * qmc.Sobol(d=self.dim, scramble=True, seed=rng).random(self.candidates)
        mask = rng.random((self.candidates, self.dim)) <= min(20.0 / self.dim, 1.0)
        mask[np.arange(self.candidates), rng.integers(self.dim, size=self.candidates)] = True  # at least one moves
        candidates = np.where(mask, box, centre)
        normal = rng.standard_normal((self.samples, len(OUTCOME)))  # the same draws for every candidate
        mean, std = gp.predict(candidates)
        ahead, left, length = (mean[:, None, k] + std[:, None, k] * normal[:, k] for k in range(len(OUTCOME)))
        displacement = np.stack([ahead, left], axis=-1)
        fitness = displacement_fitness(displacement, np.maximum(length, np.hypot(ahead, left)), self.targets[task])[0]
        improvement = np.maximum(fitness - self._y[local, task].max(), 0.0).mean(axis=1)  # expected improvement
        return candidates[int(np.argmax(improvement))]


class _LocalGP:
    """A Matern 5/2 GP with one length scale per dimension, a signal and a noise variance, on standardised
    values (scikit-learn; several columns of values share the kernel), conditioned on its data with
    parameters `theta`; without, they are fitted by marginal likelihood (`iterations` of L-BFGS-B), always
    from the same starting values."""

    def __init__(self, x: np.ndarray, y: np.ndarray, theta: np.ndarray | None = None, iterations: int = 0) -> None:
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.gaussian_process import GaussianProcessRegressor

        def optimise(objective, start, bounds):
            result = minimize(
                objective, start, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": iterations}
            )
            return result.x, result.fun

        kernel = _kernel(x.shape[1])
        if theta is not None:
            kernel = kernel.clone_with_theta(theta)
        self.model = GaussianProcessRegressor(
            kernel, optimizer=None if theta is not None else optimise, normalize_y=True
        )
        with warnings.catch_warnings():  # a length scale at its bound is expected (an irrelevant weight), not news
            warnings.simplefilter("ignore", ConvergenceWarning)
            self.model.fit(x, y)
        self.theta = self.model.kernel_.theta
        self.length_scales = np.atleast_1d(self.model.kernel_.k1.k2.length_scale).astype(float)

    def predict(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.model.predict(points, return_std=True)


def _with_companions(directions: tuple[float, ...], regions: int, step: float = 20.0) -> list[float]:
    """The directions, then companions up to `regions` in all: the first direction +-step, +-2 step, ...,
    skipping any already there."""
    chosen, k = list(directions), 1
    while len(chosen) < regions:
        for companion in (directions[0] + k * step, directions[0] - k * step):
            if len(chosen) < regions and all(abs(companion - d) > 1e-9 for d in chosen):
                chosen.append(companion)
        k += 1
    return chosen


def _kernel(dim: int):
    """The kernel and its parameters' starting values and bounds (TuRBO's bounds)."""
    from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel

    return ConstantKernel(1.0, (0.05, 20.0)) * Matern(np.full(dim, 0.5), (0.005, 2.0), nu=2.5) + WhiteKernel(
        0.005, (5e-4, 0.2)
    )
