"""The learners (sim/learners): progress on synthetic objectives, determinism, replay, batches, settings,
the GP behind BO and the HyperNEAT substrate query. No simulation: every objective here is a formula.

Measured with spider9 (18 weights) on f(x) = -||x - c||^2, c fixed inside the cube (values from seeds 0-4):
  random search, best after 1000: -0.50 .. -0.74
  random search, best after  120: -0.70 .. -1.04
  BO,            best after  120: -0.047 .. -0.098
  CMA-ES,        best after 1000: -0.004 .. -0.00006
  HyperNEAT,     best after 1000: -0.40 .. -0.46 (after 300 it is still behind random search on 9 of 10 seeds:
                 its first generation of CPPNs, saturated at the cube's faces, scores about -3)
"""

import math
import random
import sys
import threading

import numpy as np
import pytest
from support import told

from robotctl.core.body import load_body
from robotctl.core.topology import topology
from robotctl.sim.learners import LEARNERS, make_learner
from robotctl.sim.learners.base import GlobalRandomState, ReplayMismatch
from robotctl.sim.learners.bayesian import BayesianOptimisation
from robotctl.sim.learners.gp import GaussianProcess, matern52
from robotctl.sim.learners.hyperneat import HyperNeat

TOPOLOGY = topology(load_body("spider9"))
DIM = TOPOLOGY.n_weights
OPTIMUM = 0.2 + 0.6 * np.random.default_rng(12345).random(DIM)  # inside the cube, away from its faces
EXPECTED_BATCH = {"hyperneat": 20, "cmaes": 4 + int(3 * math.log(DIM)), "random": 10}  # bo: 50, then 1


@pytest.fixture(autouse=True, scope="module")
def single_threaded_blas():
    """BO's many small linear-algebra calls run several times slower with OpenBLAS's worker threads on a
    busy machine; one thread for this module, as `robotctl learn` does for its driver."""
    from robotctl.sim.learning.executors import one_blas_thread

    with one_blas_thread():
        yield


def objective(points: np.ndarray, optimum: np.ndarray = OPTIMUM) -> np.ndarray:
    return -((np.asarray(points) - optimum) ** 2).sum(axis=1)


def best_after(learner, budget: int, f=objective) -> float:
    """Best value within the first `budget` evaluations; a last partial batch is evaluated but not told,
    as `run.learn` does."""
    best, done = -math.inf, 0
    while done < budget:
        points = learner.ask()[: budget - done]
        values = f(points)
        if len(points) == learner.batch_size:
            learner.tell(points, told(learner, values))
        best, done = max(best, float(values.max())), done + len(points)
    return best


def trace(learner, rounds: int) -> list[np.ndarray]:
    """The proposals of `rounds` ask/tell rounds on the objective."""
    proposals = []
    for _ in range(rounds):
        points = learner.ask()
        proposals.append(points)
        learner.tell(points, told(learner, objective(points)))
    return proposals


def rounds_for(name: str) -> int:
    return 3 if name == "bo" else 4  # bo: the 50 LHS points and two acquisition maxima


# --- progress on a synthetic objective ---------------------------------------------------------------


def test_bo_beats_random_search_and_gets_close_to_the_optimum():
    bo = best_after(make_learner("bo", TOPOLOGY, 0), 120)
    rs = best_after(make_learner("random", TOPOLOGY, 0), 120)
    assert bo > rs
    assert bo > -0.15  # measured -0.047 .. -0.098 over seeds 0-4; random search -0.70 .. -1.04
    assert rs < -0.5


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cmaes_beats_random_search_and_gets_close_to_the_optimum(seed):
    cma = best_after(make_learner("cmaes", TOPOLOGY, seed), 1000)
    rs = best_after(make_learner("random", TOPOLOGY, seed), 1000)
    assert cma > rs
    assert cma > -0.01  # measured -0.0042 (seed 0) .. -0.00006; random search -0.65 .. -0.74
    assert best_after(make_learner("cmaes", TOPOLOGY, seed), 300) > best_after(
        make_learner("random", TOPOLOGY, seed), 300
    )


def test_hyperneat_beats_random_search_on_the_same_budget_and_seeds():
    seeds, budget = range(5), 1000
    hyperneat = [best_after(make_learner("hyperneat", TOPOLOGY, s), budget) for s in seeds]
    rs = [best_after(make_learner("random", TOPOLOGY, s), budget) for s in seeds]
    assert all(h > r for h, r in zip(hyperneat, rs)), (hyperneat, rs)
    # measured: HyperNEAT mean -0.43, random search mean -0.67
    assert np.mean(hyperneat) > np.mean(rs) + 0.15


def test_hyperneat_finds_a_regular_optimum():
    """A constant weight vector is what a CPPN expresses easily: HyperNEAT should hit it (measured:
    |best| < 0.01 after 1000 evaluations on 9 of 10 seeds; random search stays near -0.6)."""
    constant = np.full(DIM, 0.7)
    best = best_after(make_learner("hyperneat", TOPOLOGY, 0), 1000, lambda x: objective(x, constant))
    assert best > -0.01
    assert best_after(make_learner("random", TOPOLOGY, 0), 1000, lambda x: objective(x, constant)) < -0.3


def test_bo_finds_the_optimum_of_a_2d_quadratic_precisely():
    optimum = np.array([0.3, 0.65])
    for seed in (0, 1):
        bo = BayesianOptimisation(2, seed, initial_samples=10, alpha=0.1, length_scale=0.5)
        best = best_after(bo, 30, lambda x: objective(x, optimum))
        x = bo.gp.x[int(np.argmax(bo.gp.y))]
        assert best > -1e-4  # measured -2.9e-6 .. -2.2e-5 (0.002 .. 0.005 from the optimum), seeds 0-5
        assert np.linalg.norm(x - optimum) < 0.01
        assert best > max(objective(bo.gp.x[:10], optimum)) + 1e-3  # beyond the 10 LHS samples


# --- determinism -------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", LEARNERS)
def test_same_seed_same_proposals_different_seed_different(name):
    first = trace(make_learner(name, TOPOLOGY, 3), rounds_for(name))
    again = trace(make_learner(name, TOPOLOGY, 3), rounds_for(name))
    assert len(first) == len(again)
    for a, b in zip(first, again):
        assert np.array_equal(a, b)
    other = trace(make_learner(name, TOPOLOGY, 4), rounds_for(name))
    if name == "kin":  # its first batch is the body's transplants, whatever the seed
        assert np.array_equal(first[0], other[0])
        first, other = first[1:], other[1:]
    for a, b in zip(first, other):
        assert a.shape == b.shape and not np.allclose(a, b)


@pytest.mark.parametrize("name", LEARNERS)
def test_a_negative_seed_is_deterministic_or_refused(name):
    """`robotctl learn --seed` takes any int. A seed must give the same run twice (so it can be resumed)
    or be refused; CmaEs passes seed + 1 to cma, for which 0 means "seed from the clock"."""
    try:
        first = trace(make_learner(name, TOPOLOGY, -1), 2)
    except ValueError:
        return  # refused (bo and random: numpy's SeedSequence wants non-negative seeds)
    again = trace(make_learner(name, TOPOLOGY, -1), 2)
    for a, b in zip(first, again):
        assert np.array_equal(a, b), f"{name} with seed -1 is not reproducible"


@pytest.mark.parametrize("name", ["hyperneat", "cmaes"])
def test_learner_calls_leave_the_global_generators_alone(name):
    random.seed(11)
    np.random.seed(12)
    expected = [random.random() for _ in range(5)], np.random.random(5)
    random.seed(11)
    np.random.seed(12)
    head = random.random(), np.random.random()
    trace(make_learner(name, TOPOLOGY, 0), 2)
    rest = [random.random() for _ in range(4)], np.random.random(4)
    assert [head[0], *rest[0]] == expected[0]
    assert np.array_equal(np.concatenate([[head[1]], rest[1]]), expected[1])


@pytest.fixture
def frequent_thread_switches():
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-5)  # many thread switches inside the learners' calls
    yield
    sys.setswitchinterval(interval)


def run_threads(*targets, timeout: float = 120) -> None:
    errors: list[BaseException] = []

    def guarded(target):
        def run():
            try:
                target()
            except BaseException as exc:
                errors.append(exc)

        return run

    threads = [threading.Thread(target=guarded(t)) for t in targets]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout)
    assert not any(t.is_alive() for t in threads), "a thread did not finish"
    assert not errors, errors


@pytest.mark.parametrize("name", ["hyperneat", "cmaes"])
def test_concurrent_learners_with_one_seed_match_an_undisturbed_one(name, frequent_thread_switches):
    """Two learners with the same seed in two threads, each thread also reseeding and drawing from the
    global `random` and `numpy.random` generators between its learner's calls, propose exactly what a single
    undisturbed learner proposes.

    The threads alternate phases (a barrier): the "other code" of one thread never runs while the other
    thread's learner is inside a call. GlobalRandomState cannot protect against that case - a draw from
    the global generators in another thread during a learner's call takes a number from the learner's
    swapped-in state (tried: 5 of 5 such runs diverged) - only against draws between calls and against
    other learners' calls, which take the same lock."""
    rounds = 8
    reference = trace(make_learner(name, TOPOLOGY, 7), rounds)
    learners = [make_learner(name, TOPOLOGY, 7) for _ in range(2)]
    barrier = threading.Barrier(2, timeout=60)
    results: dict[int, list] = {}

    def work(k: int) -> None:
        proposals = []
        try:
            for r in range(rounds):
                barrier.wait()
                random.seed(1000 * k + r)  # other code, between the learner's calls
                np.random.seed(2000 * k + r)
                for _ in range(25):
                    random.random()
                    np.random.random()
                barrier.wait()
                points = learners[k].ask()
                proposals.append(points)
                learners[k].tell(points, objective(points))
        except BaseException:
            barrier.abort()
            raise
        results[k] = proposals

    run_threads(lambda: work(0), lambda: work(1))
    for k in range(2):
        assert len(results[k]) == rounds
        for a, b in zip(reference, results[k]):
            assert np.array_equal(a, b)


def _traced_while_creating(learner, rounds: int, create_one) -> list[np.ndarray]:
    """The learner's proposals over `rounds`, while another thread keeps creating learners (`create_one(seed)`)."""
    done = threading.Event()
    results: list[np.ndarray] = []

    def run() -> None:
        try:
            results.extend(trace(learner, rounds))
        finally:
            done.set()

    def create() -> None:
        seed = 100
        while not done.is_set():
            create_one(seed)
            seed += 1

    run_threads(run, create)
    return results


@pytest.mark.parametrize("creator", ["make_learner", "GlobalRandomState"])
@pytest.mark.parametrize("name", ["hyperneat", "cmaes"])
def test_a_learner_is_undisturbed_by_learners_created_in_another_thread(name, creator, frequent_thread_switches):
    """What `run_experiment` does: its driver threads create learners (`learn` -> `make_learner`) while
    other runs' learners are inside `tell`. Creating a learner (or the GlobalRandomState of one) must not
    touch the state of a running learner. A race: each trial may or may not hit it."""
    rounds = {"hyperneat": 40, "cmaes": 120}[name]  # about 0.3 s a trial each
    reference = trace(make_learner(name, TOPOLOGY, 7), rounds)
    create_one = {
        "make_learner": lambda seed: make_learner(name, TOPOLOGY, seed),
        "GlobalRandomState": GlobalRandomState,
    }[creator]
    for trial in range(3):
        results = _traced_while_creating(make_learner(name, TOPOLOGY, 7), rounds, create_one)
        for a, b in zip(reference, results, strict=True):
            assert np.array_equal(a, b), (
                f"trial {trial}: a {creator} created in another thread changed a running learner's proposals"
            )


# --- batches -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", LEARNERS)
def test_batch_size_is_the_length_of_ask_and_points_lie_in_the_cube(name):
    learner = make_learner(name, TOPOLOGY, 1)
    for r in range(rounds_for(name)):
        size = learner.batch_size
        points = learner.ask()
        assert points.shape == (size, DIM)
        assert np.all((points >= 0.0) & (points <= 1.0))
        if name == "bo":
            assert size == (50 if r == 0 else 1)
        elif name in ("turbo", "kin"):
            assert size == (10 if r == 0 else 1)
        else:
            assert size == EXPECTED_BATCH[name]
        learner.tell(points, told(learner, objective(points)))


def test_bo_first_batch_is_a_latin_hypercube_of_50_points():
    points = make_learner("bo", TOPOLOGY, 5).ask()
    assert points.shape == (50, DIM)
    cells = np.floor(points * 50).astype(int)
    for d in range(DIM):  # exactly one point in each [k/50, (k+1)/50)
        assert sorted(cells[:, d]) == list(range(50))


def test_bo_after_part_of_the_initial_batch_asks_for_the_rest():
    bo = make_learner("bo", TOPOLOGY, 5)
    lhs = bo.ask()
    bo.tell(lhs[:20], objective(lhs[:20]))
    assert bo.batch_size == 30
    assert np.array_equal(bo.ask(), lhs[20:])
    bo.tell(lhs[20:], objective(lhs[20:]))
    assert bo.batch_size == 1 and bo.ask().shape == (1, DIM)


# --- replay ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", LEARNERS)
def test_replaying_history_reproduces_the_next_proposal(name):
    original = make_learner(name, TOPOLOGY, 2)
    history = [(p, objective(p)) for p in trace(original, rounds_for(name))]
    upcoming = original.ask()
    fresh = make_learner(name, TOPOLOGY, 2)
    for points, values in history:
        fresh.replay(points, told(fresh, values))
    assert fresh.batch_size == original.batch_size
    assert np.array_equal(fresh.ask(), upcoming)


@pytest.mark.parametrize("name", ["hyperneat", "cmaes", "random"])
def test_replaying_points_the_seed_would_not_propose_raises(name):
    own = make_learner(name, TOPOLOGY, 2).ask()
    foreign = make_learner(name, TOPOLOGY, 9).ask()
    with pytest.raises(ReplayMismatch, match="seed 2"):
        make_learner(name, TOPOLOGY, 2).replay(foreign, objective(foreign))
    nudged = own.copy()
    nudged[0, 0] += 1e-6 if own[0, 0] < 0.5 else -1e-6
    with pytest.raises(ReplayMismatch):
        make_learner(name, TOPOLOGY, 2).replay(nudged, objective(nudged))
    with pytest.raises(ReplayMismatch):
        make_learner(name, TOPOLOGY, 2).replay(own[:-1], objective(own[:-1]))  # a short batch
    # a correct first batch, then a wrong second one
    learner = make_learner(name, TOPOLOGY, 2)
    learner.replay(own, objective(own))
    with pytest.raises(ReplayMismatch):
        learner.replay(own, objective(own))


# --- BO settings and the GP --------------------------------------------------------------------------


def test_bo_settings_are_overridable():
    bo = make_learner("bo", TOPOLOGY, 0, alpha=2.0, length_scale=0.5, initial_samples=8)
    assert (bo.alpha, bo.gp.length_scale, bo.initial_samples) == (2.0, 0.5, 8)
    first = bo.ask()
    assert first.shape == (8, DIM)
    assert sorted(np.floor(first[:, 0] * 8).astype(int)) == list(range(8))
    bo.tell(first, objective(first))
    assert bo.batch_size == 1
    x = np.clip(first[:5] + 0.05 * np.random.default_rng(0).standard_normal((5, DIM)), 0.0, 1.0)  # near the data
    mean, std = bo.gp.predict(x)
    assert np.allclose(bo.acquisition(x), mean + 2.0 * std)
    # the length scale reaches the kernel: a longer one correlates the data with points further away
    short = make_learner("bo", TOPOLOGY, 0, initial_samples=8)
    short.tell(first, objective(first))
    assert np.all(short.gp.predict(x)[1] > std + 0.05)


def test_bo_direct_optimizer_returns_a_point_in_the_cube():
    bo = make_learner("bo", TOPOLOGY, 0, optimizer="direct", initial_samples=6, direct_maxfun=300)
    first = bo.ask()
    bo.tell(first, objective(first))
    point = bo.ask()
    assert point.shape == (1, DIM)
    assert np.all((point >= 0.0) & (point <= 1.0))
    # DIRECT samples the centre first and returns the best point it saw
    assert bo.acquisition(point)[0] >= bo.acquisition(np.full(DIM, 0.5))[0] - 1e-12


def test_bo_unknown_optimizer_is_refused():
    with pytest.raises(ValueError, match="unknown optimizer 'lbfgs'"):
        make_learner("bo", TOPOLOGY, 0, optimizer="lbfgs")


def _full_kernel(x: np.ndarray, gp: GaussianProcess) -> np.ndarray:
    sq = ((x[:, None, :] - x[None, :, :]) ** 2).sum(-1)
    return matern52(sq, gp.variance, gp.length_scale) + gp.noise * np.eye(len(x))


def test_gp_fits_training_values_and_reverts_to_the_prior_far_away():
    rng = np.random.default_rng(4)
    x = rng.random((30, 3))
    y = np.sin(3 * x[:, 0]) + x[:, 1] ** 2 - x[:, 2]
    gp = GaussianProcess(3, variance=2.0, length_scale=0.2, noise=0.001)
    mean, std = gp.predict(x[:2])  # no data: the prior
    assert np.allclose(mean, 0.0) and np.allclose(std, math.sqrt(2.0))
    for xi, yi in zip(x, y):
        gp.add(xi, yi)
    mean, std = gp.predict(x)
    assert np.max(np.abs(mean - y)) < 0.005
    assert np.all(std < 0.05)  # about sqrt(noise) at the data
    far = np.array([[5.0, 5.0, 5.0], [-4.0, 0.5, 9.0]])
    mean, std = gp.predict(far)
    assert np.allclose(mean, y.mean(), atol=1e-9)
    assert np.allclose(std, math.sqrt(2.0), atol=1e-9)


def test_gp_incremental_cholesky_equals_a_factorisation_from_scratch():
    rng = np.random.default_rng(8)
    x = rng.random((300, 4))  # beyond the initial capacity of 256: the factor is grown once
    gp = GaussianProcess(4)
    for xi in x:
        gp.add(xi, float(xi.sum()))
    assert gp.n == 300
    expected = np.linalg.cholesky(_full_kernel(x, gp))
    assert np.allclose(gp._chol[:300, :300], expected, rtol=0, atol=1e-9)
    assert np.allclose(np.triu(gp._chol[:300, :300], 1), 0.0)
    # and the prediction equals the textbook formula with that factor
    probe = rng.random((7, 4))
    k = matern52(((probe[:, None, :] - x[None, :, :]) ** 2).sum(-1), gp.variance, gp.length_scale)
    inverse = np.linalg.inv(_full_kernel(x, gp))
    y = x.sum(1)
    mean, std = gp.predict(probe)
    assert np.allclose(mean, y.mean() + k @ inverse @ (y - y.mean()), atol=1e-7)
    assert np.allclose(std**2, gp.variance - np.einsum("ij,jk,ik->i", k, inverse, k), atol=1e-7)


# --- HyperNEAT ---------------------------------------------------------------------------------------


def test_hyperneat_outputs_are_a_function_of_the_weight_coordinates():
    coordinates = TOPOLOGY.weight_coordinates()
    points = HyperNeat(DIM, 0, coordinates).ask()
    # each CPPN maps a weight's 6-D coordinate to its value: permuting the coordinates permutes the values
    order = np.random.default_rng(0).permutation(DIM)
    permuted = HyperNeat(DIM, 0, [coordinates[i] for i in order]).ask()
    assert np.array_equal(permuted, points[:, order])
    # identical coordinates give identical values; distinct ones (spider9's are) usually differ
    same = HyperNeat(DIM, 0, [coordinates[0]] * DIM).ask()
    assert np.all(same == same[:, :1])
    assert np.array_equal(same[:, 0], points[:, 0])
    distinct = [len(np.unique(row)) for row in points]
    assert sum(n >= DIM // 2 for n in distinct) >= 15, distinct


def test_hyperneat_checks_the_number_of_coordinates():
    with pytest.raises(ValueError, match="17 weight coordinates for 18 weights"):
        HyperNeat(DIM, 0, TOPOLOGY.weight_coordinates()[:-1])


def test_hyperneat_population_setting_sets_the_batch():
    learner = make_learner("hyperneat", TOPOLOGY, 0, population=10)
    for points in trace(learner, 3):
        assert points.shape == (10, DIM)
        assert np.all((points >= 0.0) & (points <= 1.0))
    assert learner.batch_size == 10 and learner.generation == 3


def test_hyperneat_keeps_the_best_genome():
    learner = make_learner("hyperneat", TOPOLOGY, 0)
    points = learner.ask()
    values = objective(points)
    learner.tell(points, values)
    assert np.array_equal(learner.ask()[0], points[np.argmax(values)])


def test_hyperneat_tournament_and_mutation_settings_are_honoured():
    # tournaments far larger than the population always pick the best; without mutation every child is
    # then a copy (crossover of the best with itself): the whole next generation proposes the best point
    copies = make_learner("hyperneat", TOPOLOGY, 0, tournament_size=400, mutation_probability=0.0)
    points = copies.ask()
    values = objective(points)
    copies.tell(points, values)
    assert np.array_equal(copies.ask(), np.repeat(points[None, np.argmax(values)], 20, axis=0))
    # with mutation always on, the children are mutated copies of the best: not all of them are the best
    mutants = make_learner("hyperneat", TOPOLOGY, 0, tournament_size=400, mutation_probability=1.0)
    assert np.array_equal(mutants.ask(), points)  # the same first generation
    mutants.tell(points, values)
    following = mutants.ask()
    assert np.array_equal(following[0], points[np.argmax(values)])
    assert sum(not np.array_equal(row, following[0]) for row in following[1:]) >= 10
    # the default (tournament 4, mutation 0.8) differs from both
    default = make_learner("hyperneat", TOPOLOGY, 0)
    default.tell(default.ask(), values)
    assert not np.array_equal(default.ask(), following)


# --- make_learner ------------------------------------------------------------------------------------


def test_make_learner_names_the_known_learners():
    with pytest.raises(ValueError, match="unknown learner 'nope'") as error:
        make_learner("nope", TOPOLOGY, 0)
    for name in ("bo", "turbo", "kin", "hyperneat", "cmaes", "random"):
        assert name in str(error.value)
    assert LEARNERS == ("bo", "turbo", "kin", "hyperneat", "cmaes", "random")
