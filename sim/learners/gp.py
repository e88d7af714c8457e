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
    def __init__(self, dim: int, variance: float = 1.0, length_scale: float = 0.2, noise: float = 0.001, capacity: int = 256) -> None:
        self.dim, self.variance, self.length_scale, self.noise = dim, variance, length_scale, noise
        self.n = 0
        self._x = np.empty((capacity, dim))
        self._y = np.empty(capacity)
        self._chol = np.zeros((capacity, capacity))  # lower triangular, valid in [:n, :n]
        self._alpha: np.ndarray | None = None  # L^-1 (y - prior mean), for the current n

    @property
    def x(self) -> np.ndarray:
        return self._x[: self.n]

    @property
    def y(self) -> np.ndarray:
        return self._y[: self.n]

    def _grow(self) -> None:
        capacity = 2 * len(self._y)
        x, y, chol = np.empty((capacity, self.dim)), np.empty(capacity), np.zeros((capacity, capacity))
        x[: self.n], y[: self.n], chol[: self.n, : self.n] = self.x, self.y, self._chol[: self.n, : self.n]
        self._x, self._y, self._chol = x, y, chol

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

    def predict(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and standard deviation of the latent function at each row of `points`."""
        prior_mean = float(self.y.mean()) if self.n else 0.0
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
