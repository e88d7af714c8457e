"""The CPG: coupled differential oscillators (paper section 3.2), one implementation for simulator and robot.

Per oscillator i an x- and a y-neuron:
    dx_i/dt = w_yx,i * y_i + sum_j w_ji * x_j        dy_i/dt = w_xy,i * x_i
with w_yx,i = -w_xy,i and w_ji = -w_ij, so the system matrix A of the state s = [x_0..x_{n-1}, y_0..y_{n-1}]
is antisymmetric: its flow preserves |s| and every output stays bounded. The output is tanh(x_i) in [-1, 1]
(w_xo = 1), scaled to the joint range.

Integration is one classic RK4 step per control tick. For a linear system s' = A s one RK4 step of length h
is exactly s <- (I + hA + (hA)^2/2 + (hA)^3/6 + (hA)^4/24) s, so a step is one matrix-vector product with
precomputed powers of A: no allocation per tick, and any step length (a late tick integrates the true elapsed
time) costs the same.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

INITIAL_X = -math.sqrt(2) / 2  # the paper's (x, y) = (-sqrt2/2, +sqrt2/2)
INITIAL_Y = math.sqrt(2) / 2


def cpg_matrix(
    n_oscillators: int, couplings: Sequence[tuple[int, int]], weights: Sequence[float] | np.ndarray
) -> np.ndarray:
    """The system matrix A for weights in the topology's layout (oscillator weights, then couplings)."""
    n = n_oscillators
    w = np.asarray(weights, dtype=float)
    if w.shape != (n + len(couplings),):
        raise ValueError(
            f"expected {n + len(couplings)} weights ({n} oscillators + {len(couplings)} couplings), got {w.size}"
        )
    a = np.zeros((2 * n, 2 * n))
    for i in range(n):
        a[n + i, i] = w[i]  # dy_i/dt = w_xy,i x_i
        a[i, n + i] = -w[i]  # dx_i/dt = w_yx,i y_i = -w_xy,i y_i
    for k, (i, j) in enumerate(couplings):
        a[j, i] = w[n + k]  # x_i -> x_j
        a[i, j] = -w[n + k]  # x_j -> x_i
    return a


class Cpg:
    """A CPG instance with state; `step(dt)` advances it and returns the joint targets in radians."""

    def __init__(self, matrix: np.ndarray, amplitude: float) -> None:
        self.n = matrix.shape[0] // 2
        self.amplitude = float(amplitude)
        # Taylor terms of RK4's step polynomial, stacked: rows k*2n..(k+1)*2n-1 hold A^(k+1)/(k+1)!.
        powers, term = [], np.eye(2 * self.n)
        for k in range(1, 5):
            term = term @ matrix / k
            powers.append(term)
        self._terms = np.vstack(powers)
        self._state = np.empty(2 * self.n)
        self._products = np.empty(8 * self.n)
        self._products_by_term = self._products.reshape(4, 2 * self.n)  # a view: same memory
        self._h = np.empty(4)
        self._delta = np.empty(2 * self.n)
        self._outputs = np.empty(self.n)
        self.reset()

    @classmethod
    def from_weights(
        cls, n_oscillators: int, couplings: Sequence[tuple[int, int]], weights: np.ndarray, amplitude: float
    ) -> Cpg:
        return cls(cpg_matrix(n_oscillators, couplings, weights), amplitude)

    @property
    def state(self) -> np.ndarray:
        return self._state

    def reset(self) -> None:
        self._state[: self.n] = INITIAL_X
        self._state[self.n :] = INITIAL_Y

    def outputs(self) -> np.ndarray:
        """Joint targets for the current state (a buffer reused by every call)."""
        np.tanh(self._state[: self.n], out=self._outputs)
        self._outputs *= self.amplitude
        return self._outputs

    def step(self, dt: float) -> np.ndarray:
        if not 0.0 < dt < math.inf:
            raise ValueError(f"CPG step must be positive and finite, got dt={dt!r}")
        h = self._h
        h[0] = dt
        h[1] = dt * dt
        h[2] = h[1] * dt
        h[3] = h[2] * dt
        np.dot(self._terms, self._state, out=self._products)
        np.dot(h, self._products_by_term, out=self._delta)
        self._state += self._delta
        return self.outputs()
