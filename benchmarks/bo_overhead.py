"""BO overhead per proposal: GP update plus acquisition maximisation, at n = 50, 300 and 1500 observations
for D = 18 and 34, against the original's approach (the GP refactored from scratch every step) measured
side by side, and the acquisition value the batched maximiser finds against scipy's DIRECT-L. Then turbo's
overhead per proposal (the mean over a whole refit cycle, one refit per direction; one direction and five) at n = 50
and 300, as a share of a 60-s evaluation of spider9 (D = 18) and spider17 (D = 34) timed on the same core.

    python benchmarks/bo_overhead.py [--repeats 5] [--json]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core, like a learning driver beside its workers

import argparse
import json
import statistics
import time

import numpy as np
from scipy.linalg import cho_factor

from robotctl.sim.learners.bayesian import BayesianOptimisation
from robotctl.sim.learners.gp import _sq_dist, matern52
from robotctl.sim.learners.turbo import TrustRegionBO


def history(dim: int, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Observations shaped like a BO run's: 50 space-filling points, then local steps around the best ones,
    scored by a smooth objective with its optimum inside the cube."""
    rng = np.random.default_rng(seed)
    centre = rng.uniform(0.3, 0.7, dim)
    objective = lambda x: 2.0 * np.exp(-np.sum((x - centre) ** 2, axis=-1) / 0.5) - 0.2
    x = list(rng.random((min(n, 50), dim)))
    y = [objective(p) for p in x]
    while len(x) < n:
        best = x[int(np.argmax(y))]
        point = np.clip(best + 0.1 * rng.standard_normal(dim), 0, 1)
        x.append(point)
        y.append(objective(point))
    return np.array(x), np.array(y)


def bo_with(dim: int, x: np.ndarray, y: np.ndarray, **settings) -> BayesianOptimisation:
    bo = BayesianOptimisation(dim, seed=1, **settings)
    bo.tell(x, y)
    return bo


def time_proposal(bo: BayesianOptimisation, new_x: np.ndarray, new_y: float) -> float:
    """One BO step as the learner does it: add the last observation, then maximise the acquisition."""
    start = time.perf_counter()
    bo.tell(new_x[None, :], np.array([new_y]))
    bo.maximise_acquisition()
    return time.perf_counter() - start


def time_refactor(x: np.ndarray, bo: BayesianOptimisation) -> float:
    """The original's GP update: the kernel matrix rebuilt and factorised from scratch (no acquisition)."""
    start = time.perf_counter()
    k = matern52(_sq_dist(x, x), bo.gp.variance, bo.gp.length_scale) + bo.gp.noise * np.eye(len(x))
    cho_factor(k, lower=True, check_finite=False)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = []
    for dim in (18, 34):
        for n in (50, 300, 1500):
            x, y = history(dim, n + args.repeats)
            bo = bo_with(dim, x[:n], y[:n])
            proposal = statistics.median(time_proposal(bo, x[n + k], y[n + k]) for k in range(args.repeats))
            refactor = statistics.median(time_refactor(x[: n + k + 1], bo) for k in range(args.repeats))
            rows.append({"dim": dim, "n": n, "proposal_ms": 1000 * proposal, "refactor_only_ms": 1000 * refactor})
            print(
                f"D={dim:2d} n={n:5d}  proposal {1000 * proposal:7.1f} ms (incremental GP + batched acquisition)   "
                f"GP refactored from scratch alone {1000 * refactor:7.1f} ms",
                flush=True,
            )
    comparison = []
    for dim, n in ((18, 50), (34, 50), (18, 300), (34, 300), (18, 1500)):
        for seed in range(3):
            x, y = history(dim, n, seed)
            batched, direct = bo_with(dim, x, y), bo_with(dim, x, y, optimizer="direct")
            start = time.perf_counter()
            point_b = batched.maximise_acquisition()
            time_b = time.perf_counter() - start
            start = time.perf_counter()
            point_d = direct.maximise_acquisition()
            time_d = time.perf_counter() - start
            value_b, value_d = float(batched.acquisition(point_b)[0]), float(batched.acquisition(point_d)[0])
            comparison.append(
                {
                    "dim": dim,
                    "n": n,
                    "seed": seed,
                    "batched": value_b,
                    "direct_l": value_d,
                    "batched_s": time_b,
                    "direct_l_s": time_d,
                }
            )
            print(
                f"D={dim:2d} n={n:5d} data {seed}  max UCB found: batched {value_b:.5f} in {time_b:.3f} s, "
                f"DIRECT-L {value_d:.5f} in {time_d:.2f} s  ({100 * (value_b - value_d) / abs(value_d):+.3f} %)",
                flush=True,
            )
    wins = sum(c["batched"] >= c["direct_l"] for c in comparison)
    worst = min(100 * (c["batched"] - c["direct_l"]) / abs(c["direct_l"]) for c in comparison)
    print(f"batched >= DIRECT-L in {wins} of {len(comparison)} cases; worst shortfall {worst:+.3f} %")
    turbo = turbo_overhead()
    if args.json:
        print(json.dumps({"overhead": rows, "acquisition": comparison, "turbo": turbo}, indent=2))


def evaluation_seconds(body: str) -> float:
    """One 60-s evaluation of a fixed random controller (what a proposal's overhead is a share of)."""
    from robotctl.core.body import load_body
    from robotctl.core.controller import MAX_WEIGHT, Controller
    from robotctl.core.modules import load_module_set
    from robotctl.core.topology import topology
    from robotctl.sim.simulator import evaluate

    loaded = load_body(body)
    topo = topology(loaded)
    weights = (2 * np.random.default_rng(1).random(topo.n_weights) - 1) * MAX_WEIGHT
    start = time.perf_counter()
    evaluate(loaded, Controller(topo, weights, 0.0, load_module_set(None).hinge.range_rad))
    return time.perf_counter() - start


def outcomes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Outcomes (ahead, left, path length) for turbo: ahead the smooth objective, left another smooth function."""
    left = 0.3 * np.sin(3.0 * np.atleast_2d(x)[:, 0])
    return np.column_stack([y, left, np.hypot(y, left) + 0.1])


def turbo_overhead() -> list[dict]:
    rows = []
    for body, dim in (("spider9", 18), ("spider17", 34)):
        seconds = evaluation_seconds(body)
        for directions in ((0.0,), (40.0, 20.0, 0.0, -20.0, -40.0)):
            for n in (50, 300):
                learner = TrustRegionBO(dim, seed=1, directions=directions)
                tasks = learner.tasks  # the directions and their companions: one trust region each
                x, y = history(dim, n)
                learner.tell(x, outcomes(x, y))
                told = outcomes(x[:1], y[:1])  # every later proposal is told the same outcome: no success
                for _ in range(tasks):  # each direction's first proposal fits its GPs whatever the cycle: not counted
                    learner.tell(learner.ask(), told)
                cycle = learner.refit_every * tasks  # then a whole cycle holds one refit per direction
                start = time.perf_counter()
                for _ in range(cycle):
                    learner.tell(learner.ask(), told)
                per = (time.perf_counter() - start) / cycle
                rows.append(
                    {
                        "dim": dim,
                        "directions": len(directions),
                        "regions": tasks,
                        "n": n,
                        "proposal_ms": 1000 * per,
                        "evaluation_s": seconds,
                        "share": per / seconds,
                    }
                )
                print(
                    f"turbo D={dim:2d} directions={len(directions)} regions={tasks} n={n:3d}  {1000 * per:6.1f} ms "
                    f"per proposal (mean over {cycle}) = {100 * per / seconds:4.1f} % of a 60-s {body} evaluation "
                    f"({seconds:.2f} s)",
                    flush=True,
                )
    return rows


if __name__ == "__main__":
    main()
