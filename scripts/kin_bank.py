"""The gait bank `kin` starts from (`sim/learners/kin_gaits.json`; docs/learning.md, "kin"): for each suite body and
direction of the learning table, the best gait any of its runs found, with the body's oscillators (grid cell and
joint axis) and couplings, which is what a gait is transplanted by.

    python scripts/kin_bank.py write      # from docs/data/learning-table/*.jsonl.gz; rewrites the bank
    python scripts/kin_bank.py measure    # each suite body's transplants from the others, in the simulator

`measure` is the prior's measurement, leaving each body out: every transplant kin would try first (all of them,
not only its first design's), 60 s on the nominal robot, scored for every direction; per case the best one, into
docs/data/kin-transplants.json.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
from pathlib import Path

from robotctl.core.body import SUITE, load_body
from robotctl.core.controller import MAX_WEIGHT, Controller
from robotctl.core.fitness import score
from robotctl.core.modules import load_module_set
from robotctl.core.topology import topology
from robotctl.sim.learners.kin import BANK, SCHEMA, VERSION, kin_design, load_bank
from robotctl.sim.learning.experiment import PAPER_DIRECTIONS
from robotctl.sim.learning.store import Store
from robotctl.sim.learning.transfer import merge_runs
from robotctl.sim.simulator import evaluate

ROOT = Path(__file__).resolve().parent.parent
TABLE = ROOT / "docs" / "data" / "learning-table"


def best_gaits() -> dict[tuple[str, float], dict]:
    """(body, direction) -> the best full trial of every run of the table for it."""
    best: dict[tuple[str, float], dict] = {}
    with tempfile.TemporaryDirectory() as folder:
        store = Store(Path(folder) / "table.sqlite")
        for path in sorted(TABLE.glob("*.jsonl.gz")):
            merge_runs(store, path)
        for run in store.runs():
            key = (run["config"]["body"], float(run["config"]["direction"]))
            top = store.best(run["id"])
            if top and (key not in best or top[0]["fitness"] > best[key]["fitness"]):
                best[key] = {**top[0], "run": run["id"]}
        store.close()
    return best


def write() -> None:
    gaits = []
    for (body, direction), gait in sorted(best_gaits().items()):
        topo = topology(load_body(body))
        gaits.append(
            {
                "body": body,
                "fingerprint": topo.fingerprint,
                "direction": direction,
                "fitness": round(gait["fitness"], 6),
                "run": gait["run"],
                "oscillators": [[list(o.cell), list(o.axis)] for o in topo.oscillators],
                "couplings": [list(c) for c in topo.couplings],
                "weights": gait["weights"],
            }
        )
    header = json.dumps({"schema": SCHEMA, "version": VERSION})[:-1]
    BANK.write_text(header + ', "gaits": [\n' + ",\n".join(json.dumps(g) for g in gaits) + "\n]}\n")  # a gait a line
    print(f"{len(gaits)} gaits of {len({g['body'] for g in gaits})} bodies -> {BANK.relative_to(ROOT)}")


def measure() -> None:
    amplitude, cases = load_module_set(None).hinge.range_rad, {}
    for name in SUITE:
        body, topo = load_body(name), topology(load_body(name))
        design = kin_design(topo, len(load_bank()))
        best = {d: -float("inf") for d in PAPER_DIRECTIONS}
        for point in design:
            trajectory = evaluate(body, Controller(topo, (2 * point - 1) * MAX_WEIGHT, 0.0, amplitude)).trajectory
            for d in PAPER_DIRECTIONS:
                best[d] = max(best[d], score(trajectory, d).fitness)
        cases[name] = {"transplants": len(design), "best": {f"{d:+g}": round(best[d], 4) for d in PAPER_DIRECTIONS}}
        print(f"{name}: {len(design)} transplants, best " + " ".join(f"{v:.2f}" for v in best.values()), flush=True)
    values = [v for c in cases.values() for v in c["best"].values()]
    summary = {"cases": len(values), "median": round(statistics.median(values), 4)}
    out = ROOT / "docs" / "data" / "kin-transplants.json"
    out.write_text(json.dumps({**summary, "bodies": cases}, indent=1) + "\n")
    print(f"{summary['cases']} cases, best transplant median {summary['median']:.2f} -> {out.relative_to(ROOT)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("write", "measure"))
    write() if parser.parse_args().action == "write" else measure()


if __name__ == "__main__":
    main()
