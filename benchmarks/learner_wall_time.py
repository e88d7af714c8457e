"""Wall time per evaluation of a learning run: kin against turbo at the same budget (issue 29's third goal),
the five directions learned together, measured side by side (the runs alternate, kin first on one body and
turbo first on the next, so that a machine's drift favours neither).

    python benchmarks/learner_wall_time.py [--bodies spider9,gecko12] [--evaluations 100] [--workers 2] [--json]

Each run's wall time covers the whole run: the learner's own work (kin's transplants, turbo's model) and the
evaluations it asks for, in a pool warmed up before the clock starts.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from learning_throughput import warmed_pool

from robotctl.sim.learning.executors import one_blas_thread
from robotctl.sim.learning.experiment import PAPER_DIRECTIONS
from robotctl.sim.learning.run import RunSpec, learn
from robotctl.sim.learning.store import Store

LEARNERS = ("kin", "turbo")


def seconds_per_evaluation(body: str, learner: str, evaluations: int, workers: int, folder: Path) -> float:
    spec = RunSpec(body, 0.0, learner, evaluations=evaluations, together=PAPER_DIRECTIONS)
    with warmed_pool(body, workers) as pool, one_blas_thread():
        start = time.perf_counter()
        learn(spec, Store(folder / f"{body}-{learner}.sqlite"), pool)
        return (time.perf_counter() - start) / evaluations


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bodies", default="spider9,gecko12")
    parser.add_argument("--evaluations", type=int, default=100)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for i, body in enumerate(args.bodies.split(",")):
            order = LEARNERS if i % 2 == 0 else LEARNERS[::-1]
            seconds = {}
            for learner in order:
                seconds[learner] = seconds_per_evaluation(body, learner, args.evaluations, args.workers, Path(folder))
                print(f"  {body} {learner}: {seconds[learner]:.3f} s per evaluation", flush=True)
            rows.append({"body": body, **{f"{k}_s": round(v, 4) for k, v in seconds.items()}})
    ratios = [r["kin_s"] / r["turbo_s"] for r in rows]
    summary = {
        "evaluations": args.evaluations,
        "workers": args.workers,
        "rows": rows,
        "median_ratio_kin_over_turbo": round(statistics.median(ratios), 3),
    }
    if args.json:
        print(json.dumps(summary))
        return
    for r, ratio in zip(rows, ratios):
        print(f"{r['body']:10} kin {r['kin_s']:.3f} s  turbo {r['turbo_s']:.3f} s  kin/turbo {ratio:.3f}")
    print(f"median kin/turbo: {summary['median_ratio_kin_over_turbo']:.3f}")


if __name__ == "__main__":
    main()
