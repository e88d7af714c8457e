"""The CPG (paper section 3.2, equations 1-4; reference README section 3): system matrix, RK4 stepping, state."""

from __future__ import annotations

import math
from itertools import combinations

import numpy as np
import pytest

from robotctl.core.cpg import INITIAL_X, INITIAL_Y, Cpg, cpg_matrix

RATE_HZ = 50.0
H = 1.0 / RATE_HZ
S2 = math.sqrt(2) / 2


def random_network(rng: np.random.Generator, n: int, p_couple: float = 0.5, max_w: float = 1.5):
    """n oscillators, a random subset of the pairs i < j coupled, weights uniform in [-max_w, max_w]."""
    couplings = [(i, j) for i, j in combinations(range(n), 2) if rng.random() < p_couple]
    if not couplings:
        couplings = [(0, n - 1)]
    weights = rng.uniform(-max_w, max_w, n + len(couplings))
    return couplings, weights


def rk4_textbook(a: np.ndarray, s: np.ndarray, h: float) -> np.ndarray:
    """One classic RK4 step of s' = A s, written out stage by stage."""
    f = lambda v: a @ v
    k1 = f(s)
    k2 = f(s + h / 2 * k1)
    k3 = f(s + h / 2 * k2)
    k4 = f(s + h * k3)
    return s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


# --- the system matrix -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(10))
def test_matrix_is_antisymmetric_for_random_weights_and_couplings(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 12))
    couplings, weights = random_network(rng, n) if n > 1 else ([], rng.uniform(-1.5, 1.5, 1))
    a = cpg_matrix(n, couplings, weights)
    assert a.shape == (2 * n, 2 * n)
    np.testing.assert_array_equal(a, -a.T)
    assert np.all(np.diag(a) == 0.0)
    # antisymmetric => purely imaginary spectrum => the exact flow is a rotation and preserves |s|
    assert np.max(np.abs(np.linalg.eigvals(a).real)) < 1e-9


def test_matrix_layout_follows_the_weight_order():
    # 3 oscillators, couplings (0, 1) and (1, 2): weights = [w_xy,0, w_xy,1, w_xy,2, w_01, w_12]
    w = [0.5, -0.25, 1.5, 0.75, -1.0]
    a = cpg_matrix(3, [(0, 1), (1, 2)], w)
    # state [x0, x1, x2, y0, y1, y2]
    for i in range(3):
        assert a[3 + i, i] == w[i]  # dy_i/dt = w_xy,i x_i
        assert a[i, 3 + i] == -w[i]  # dx_i/dt = w_yx,i y_i, w_yx = -w_xy
    assert a[1, 0] == 0.75 and a[0, 1] == -0.75  # x_0 -> x_1 with w_01, x_1 -> x_0 with w_10 = -w_01
    assert a[2, 1] == -1.0 and a[1, 2] == 1.0
    assert a[2, 0] == 0.0 and a[0, 2] == 0.0  # not coupled
    assert np.count_nonzero(a) == 2 * 3 + 2 * 2


@pytest.mark.parametrize("count", [0, 2, 4, 5])
def test_wrong_number_of_weights_is_refused(count):
    # 2 oscillators + 1 coupling need exactly 3 weights
    with pytest.raises(ValueError, match="expected 3 weights"):
        cpg_matrix(2, [(0, 1)], [0.5] * count)
    with pytest.raises(ValueError):
        Cpg.from_weights(2, [(0, 1)], [0.5] * count, 1.0)


# --- a lone oscillator is a sinusoid of angular frequency |w| -------------------------------------------------


@pytest.mark.parametrize("w", [0.3, 0.5, -0.8, 1.0, 1.5, -1.5])
def test_lone_oscillator_matches_the_analytic_sinusoid(w):
    # dx/dt = -w y, dy/dt = w x from (x0, y0) = (-sqrt2/2, sqrt2/2):
    #   x(t) = x0 cos(wt) - y0 sin(wt),  y(t) = x0 sin(wt) + y0 cos(wt),  amplitude 1
    cpg = Cpg.from_weights(1, [], [w], amplitude=1.0)
    steps = int(60 * RATE_HZ)
    t = H * np.arange(1, steps + 1)
    xs, ys = np.empty(steps), np.empty(steps)
    for k in range(steps):
        cpg.step(H)
        xs[k], ys[k] = cpg.state
    x_exact = -S2 * np.cos(w * t) - S2 * np.sin(w * t)
    y_exact = -S2 * np.sin(w * t) + S2 * np.cos(w * t)
    # RK4's global error at |w| h = 0.03 over 3000 steps is ~6e-7 (phase); the amplitude error ~2e-8
    assert np.max(np.abs(xs - x_exact)) < 1e-6
    assert np.max(np.abs(ys - y_exact)) < 1e-6
    amplitude = np.hypot(xs, ys)
    assert np.max(np.abs(amplitude - 1.0)) < 1e-7
    # RK4 on a rotation is (very slightly) dissipative, never expansive
    assert np.all(amplitude <= 1.0 + 1e-12)


@pytest.mark.parametrize("w", [0.3, 0.7, -1.0, 1.5, -1.5])
def test_lone_oscillator_frequency_from_zero_crossings(w):
    cpg = Cpg.from_weights(1, [], [w], amplitude=1.0)
    steps = int(60 * RATE_HZ)
    xs = np.empty(steps + 1)
    xs[0] = cpg.state[0]
    for k in range(steps):
        cpg.step(H)
        xs[k + 1] = cpg.state[0]
    t = H * np.arange(steps + 1)
    sign_change = np.nonzero(np.signbit(xs[:-1]) != np.signbit(xs[1:]))[0]
    # linear interpolation of each crossing time
    crossings = t[sign_change] - xs[sign_change] * H / (xs[sign_change + 1] - xs[sign_change])
    assert len(crossings) >= 5
    half_period = np.mean(np.diff(crossings))
    measured = math.pi / half_period
    assert measured == pytest.approx(abs(w), rel=1e-4)
    # the crossings are where x(t) = -sin(wt + pi/4) = 0 (w > 0) / -sin(pi/4 - |w| t) = 0 (w < 0)
    first = (math.pi - math.pi / 4) / abs(w) if w > 0 else (math.pi / 4) / abs(w)
    assert crossings[0] == pytest.approx(first, abs=1e-4)


def test_output_is_amplitude_times_tanh_of_x():
    cpg = Cpg.from_weights(1, [], [0.5], amplitude=0.8)
    for _ in range(37):
        out = cpg.step(H)
    assert out[0] == pytest.approx(0.8 * math.tanh(cpg.state[0]), abs=1e-15)
    assert out.shape == (1,)


# --- one step is one classic RK4 step ---------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_step_equals_textbook_rk4(seed):
    rng = np.random.default_rng(100 + seed)
    n = 7
    couplings, weights = random_network(rng, n)
    a = cpg_matrix(n, couplings, weights)
    cpg = Cpg(a, amplitude=1.0)
    # from the initial state, then from random states with random step lengths
    for h in [H, 0.125, 0.05, 0.003, 0.2]:
        before = cpg.state.copy()
        expected = rk4_textbook(a, before, h)
        cpg.step(h)
        np.testing.assert_allclose(cpg.state, expected, rtol=0, atol=1e-12)
        cpg.state[:] = rng.uniform(-1, 1, 2 * n)


# --- boundedness -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(3))
def test_outputs_bounded_over_a_long_run_with_coupled_weights(seed):
    rng = np.random.default_rng(200 + seed)
    n = 9
    couplings, weights = random_network(rng, n, p_couple=0.6)
    amplitude = 0.9
    cpg = Cpg.from_weights(n, couplings, weights, amplitude)
    norm0 = np.linalg.norm(cpg.state)  # sqrt(n): every oscillator starts on the unit circle
    assert norm0 == pytest.approx(math.sqrt(n))
    peak_out, max_norm, min_norm = 0.0, 0.0, np.inf
    for _ in range(int(600 * RATE_HZ)):  # 10 minutes at 50 Hz
        out = cpg.step(H)
        peak_out = max(peak_out, float(np.max(np.abs(out))))
        norm = float(np.linalg.norm(cpg.state))
        max_norm, min_norm = max(max_norm, norm), min(min_norm, norm)
    assert peak_out <= amplitude
    assert peak_out > 0.1 * amplitude  # it did oscillate
    # the antisymmetric system preserves |s|; RK4 may only lose a tiny bit of it
    assert max_norm <= norm0 * (1 + 1e-12)
    assert min_norm >= norm0 * (1 - 1e-3)


# --- state, reset, arguments -------------------------------------------------------------------------------------


def test_initial_state_is_the_papers_and_reset_restores_it():
    assert INITIAL_X == pytest.approx(-S2) and INITIAL_Y == pytest.approx(S2)
    rng = np.random.default_rng(7)
    n = 5
    couplings, weights = random_network(rng, n)
    cpg = Cpg.from_weights(n, couplings, weights, 1.0)
    expected = np.array([-S2] * n + [S2] * n)
    np.testing.assert_allclose(cpg.state, expected, rtol=0, atol=1e-15)
    for _ in range(123):
        cpg.step(H)
    assert np.max(np.abs(cpg.state - expected)) > 1e-3
    cpg.reset()
    np.testing.assert_allclose(cpg.state, expected, rtol=0, atol=1e-15)
    # and the run after a reset repeats the first one exactly
    first = [cpg.step(H).copy() for _ in range(10)]
    cpg.reset()
    second = [cpg.step(H).copy() for _ in range(10)]
    np.testing.assert_array_equal(np.array(first), np.array(second))


@pytest.mark.parametrize("dt", [0.0, -0.0, -0.01, float("nan")])
def test_non_positive_step_is_refused(dt):
    cpg = Cpg.from_weights(2, [(0, 1)], [0.5, -0.5, 0.3], 1.0)
    before = cpg.state.copy()
    with pytest.raises(ValueError):
        cpg.step(dt)
    np.testing.assert_array_equal(cpg.state, before)  # nothing changed


def test_step_does_not_allocate():
    rng = np.random.default_rng(3)
    n = 6
    couplings, weights = random_network(rng, n)
    cpg = Cpg.from_weights(n, couplings, weights, 1.0)
    state = cpg.state
    first = cpg.step(H)
    before = state.copy()
    for _ in range(20):
        out = cpg.step(H)
        assert out is first
        assert cpg.state is state
    assert np.shares_memory(state, cpg.state)
    assert np.shares_memory(out, cpg.outputs())
    assert cpg.outputs() is first
    # the state held from before was updated in place
    assert np.max(np.abs(state - before)) > 1e-3
    assert out.shape == (n,)


# --- late ticks: the step length is the true elapsed time ---------------------------------------------------------


def _two_halves_vs_one(a: np.ndarray, h: float, pairs: int = 5) -> tuple[Cpg, Cpg]:
    twice, once = Cpg(a, 1.0), Cpg(a, 1.0)
    for _ in range(pairs):
        twice.step(h)
        twice.step(h)
        once.step(2 * h)
    return twice, once


@pytest.mark.parametrize("h", [0.001, 0.0025, 0.005])
def test_two_steps_of_h_equal_one_step_of_2h(h):
    rng = np.random.default_rng(11)
    n = 8
    couplings, weights = random_network(rng, n)
    a = cpg_matrix(n, couplings, weights)  # spectral radius ~3.4 rad/s
    twice, once = _two_halves_vs_one(a, h)
    # both are RK4 approximations of the same flow over 10 h: they differ by O(h^5) per step
    assert np.max(np.abs(twice.state - once.state)) < 1e-8
    # and both follow the exact flow exp(10 h A) s0
    w, v = np.linalg.eig(a)
    s0 = np.array([-S2] * n + [S2] * n)
    exact = (v @ (np.exp(w * 10 * h) * np.linalg.solve(v, s0))).real
    np.testing.assert_allclose(twice.state, exact, rtol=0, atol=1e-8)
    np.testing.assert_allclose(once.state, exact, rtol=0, atol=1e-8)


def test_two_steps_vs_one_step_difference_is_fifth_order():
    # the difference is RK4's local error, O(h^5): halving h divides it by about 2^5 = 32
    rng = np.random.default_rng(11)
    couplings, weights = random_network(rng, 8)
    a = cpg_matrix(8, couplings, weights)
    diffs = []
    for h in [0.01, 0.005]:
        twice, once = _two_halves_vs_one(a, h, pairs=1)
        diffs.append(np.max(np.abs(twice.state - once.state)))
    assert diffs[1] > 0.0
    assert 20 < diffs[0] / diffs[1] < 45


def test_mixed_tick_lengths_integrate_the_elapsed_time():
    # a 50 Hz loop with jitter and one late tick (3 periods): the phase must match the elapsed time
    w = 1.2
    cpg = Cpg.from_weights(1, [], [w], 1.0)
    rng = np.random.default_rng(5)
    ticks = list(H * rng.uniform(0.8, 1.2, 200)) + [3 * H] + list(H * rng.uniform(0.8, 1.2, 200))
    for dt in ticks:
        cpg.step(float(dt))
    t = float(np.sum(ticks))
    x_exact = -S2 * math.cos(w * t) - S2 * math.sin(w * t)
    assert cpg.state[0] == pytest.approx(x_exact, abs=1e-6)
