"""A Gaussian process with a fixed Matern 5/2 kernel, grown one observation at a time.

The paper's settings (limbo): signal variance 1.0, length scale 0.2, noise variance 0.001, prior mean = the
mean of the observed values, no hyper-parameter fitting. The Cholesky factor of K + noise I is extended by
one row per observation (O(n^2)) instead of being refactored (O(n^3)); predictions score a whole batch of
points with one triangular solve.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_triangular

SQRT5 = math.sqrt(5.0)


def matern52(sq_dist: np.ndarray, variance: float, length_scale: float) -> np.ndarray:
    r = np.sqrt(np.maximum(sq_dist, 0.0)) * (SQRT5 / length_scale)
    return variance * (1.0 + r + r * r / 3.0) * np.exp(-r)


def _sq_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.maximum((a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T, 0.0)


class GaussianProcess:
    def __init__(
        self,
        dim: int,
        variance: float = 1.0,
        length_scale: float = 0.2,
        noise: float = 0.001,
        capacity: int = 256,
        prior_mean: float | None = None,
    ) -> None:
        self.dim, self.variance, self.length_scale, self.noise = dim, variance, length_scale, noise
        self.fixed_prior_mean = prior_mean  # None: the mean of the observations
        self.n = 0
        self._x = np.empty((capacity, dim))
        self._y = np.empty(capacity)
        self._chol = np.zeros((capacity, capacity))  # lower triangular, valid in [:n, :n]
        self._alpha: np.ndarray | None = None  # L^-1 (y - prior mean), for the current n

    @property
    def x(self) -> np.ndarray:
        """The observed points, (n, dim): a view of the filled part of the grown array."""
        return self._x[: self.n]

    @property
    def prior_mean(self) -> float:
        if self.fixed_prior_mean is not None:
            return self.fixed_prior_mean
        return float(self.y.mean()) if self.n else 0.0

    @property
    def y(self) -> np.ndarray:
        """The observed values, (n,)."""
        return self._y[: self.n]

    def _grow(self) -> None:
        capacity = 2 * len(self._y)
        x, y, chol = np.empty((capacity, self.dim)), np.empty(capacity), np.zeros((capacity, capacity))
        x[: self.n], y[: self.n], chol[: self.n, : self.n] = self.x, self.y, self._chol[: self.n, : self.n]
        self._x, self._y, self._chol = x, y, chol

    def subset(self, point: np.ndarray, size: int) -> GaussianProcess:
        """The same GP conditioned only on the `size` observations nearest `point`, with this GP's prior
        mean: where the kernel to farther observations is negligible, it predicts nearly the same."""
        nearest = np.sort(np.argsort(np.sum((self.x - point) ** 2, axis=1))[:size])
        local = GaussianProcess(
            self.dim, self.variance, self.length_scale, self.noise, size, prior_mean=self.prior_mean
        )
        x = self.x[nearest]
        kernel = matern52(_sq_dist(x, x), self.variance, self.length_scale) + self.noise * np.eye(size)
        local._chol[:size, :size] = np.linalg.cholesky(kernel)  # one factorisation instead of `size` updates
        local._x[:size], local._y[:size], local.n = x, self.y[nearest], size
        return local

    def add(self, x: np.ndarray, y: float) -> None:
        """Add one observation: extends the Cholesky factor by one row."""
        if self.n == len(self._y):
            self._grow()
        n = self.n
        if n:
            k = matern52(_sq_dist(x[None, :], self.x), self.variance, self.length_scale)[0]
            row = solve_triangular(self._chol[:n, :n], k, lower=True, check_finite=False)
            self._chol[n, :n] = row
            diagonal = self.variance + self.noise - row @ row
        else:
            diagonal = self.variance + self.noise
        self._chol[n, n] = math.sqrt(max(diagonal, 1e-12))
        self._x[n], self._y[n] = x, y
        self.n += 1
        self._alpha = None

    def predict_with_gradient(self, point: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
        """Posterior mean and standard deviation at one point, and their gradients (for local search).

        With a = sqrt5 / l, dk/dx = -variance * a^2 / 3 * (1 + a r) * exp(-a r) * (x - x_i).
        """
        mean, std = self.predict(point[None, :])
        chol = self._chol[: self.n, : self.n]
        diff = point[None, :] - self.x
        a = SQRT5 / self.length_scale
        r = a * np.sqrt(np.sum(diff * diff, axis=1))
        k = self.variance * (1.0 + r + r * r / 3.0) * np.exp(-r)
        jacobian = (-self.variance * a * a / 3.0 * (1.0 + r) * np.exp(-r))[:, None] * diff  # (n, D)
        weights = solve_triangular(chol, self._alpha, lower=True, trans="T", check_finite=False)  # K^-1 (y - m)
        k_solved = solve_triangular(
            chol, solve_triangular(chol, k, lower=True, check_finite=False), lower=True, trans="T", check_finite=False
        )
        dmean = jacobian.T @ weights
        dstd = -(jacobian.T @ k_solved) / max(float(std[0]), 1e-12)
        return float(mean[0]), float(std[0]), dmean, dstd

    def predict(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and standard deviation of the latent function at each row of `points`."""
        prior_mean = self.prior_mean
        if not self.n:
            return np.full(len(points), prior_mean), np.full(len(points), math.sqrt(self.variance))
        chol = self._chol[: self.n, : self.n]
        k = matern52(_sq_dist(points, self.x), self.variance, self.length_scale)  # (m, n)
        if self._alpha is None:
            self._alpha = solve_triangular(chol, self.y - prior_mean, lower=True, check_finite=False)
        v = solve_triangular(chol, k.T, lower=True, check_finite=False)  # (n, m)
        mean = prior_mean + v.T @ self._alpha
        var = np.maximum(self.variance - np.einsum("ij,ij->j", v, v), 0.0)
        return mean, np.sqrt(var)
