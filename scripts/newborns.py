"""Newborn bodies outside the suite (docs/learning.md, "kin"): five children of suite parents, made as the paper's
robots are (`robotctl body cross`), each learned by the paper's BO (300 evaluations per direction, seed 0: the
reference) and by kin learning the five directions together (100 evaluations in total, seeds 0 and 1).

    python scripts/newborns.py bodies     # examples/newborns/*.yaml, the same five every time (seeded)
    python scripts/newborns.py run [--db newborns/newborns.sqlite] [--workers 2]    # resumable
    python scripts/newborns.py export     # docs/data/newborns.jsonl.gz (no trajectories): a fresh machine merges it
    python scripts/newborns.py table      # per case, and kin at 100 against BO at 300

The parents differ in size and limb layout (spiders, geckos, babies), so the children do: 16-29 modules, 8-14
hinges, four-legged and gecko-like.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from learning_table_rendering import _cell, _complete, at, curves

from robotctl.core.body import load_body
from robotctl.core.body_generator import cross, to_yaml
from robotctl.sim.learning.executors import executor, one_blas_thread
from robotctl.sim.learning.experiment import PAPER_DIRECTIONS
from robotctl.sim.learning.run import Progress, RunSpec, learn_together
from robotctl.sim.learning.store import Store
from robotctl.sim.learning.transfer import export_runs

ROOT = Path(__file__).resolve().parent.parent
BODIES = ROOT / "examples" / "newborns"
EXPORT = ROOT / "docs" / "data" / "newborns.jsonl.gz"
PARENTS = (("spider9", "gecko7", 1), ("spider13", "babyA", 2), ("gecko12", "spider17", 3), ("babyB", "gecko17", 4),
           ("gecko7", "spider13", 5))  # fmt: skip
BO, KIN, KIN_SEEDS = 300, 100, (0, 1)


def names() -> list[str]:
    return [f"{a}-x-{b}" for a, b, _ in PARENTS]


def bodies() -> None:
    BODIES.mkdir(parents=True, exist_ok=True)
    for (a, b, seed), name in zip(PARENTS, names()):
        child = cross(load_body(a), load_body(b), seed, name=name)
        (BODIES / f"{name}.yaml").write_text(to_yaml(child))
        print(f"{name}: {len(child.modules)} modules, {len(child.hinges)} hinges")


def runs() -> list[RunSpec]:
    specs = []
    for name in names():
        path = str(BODIES / f"{name}.yaml")
        specs += [RunSpec(path, d, "bo", 0, BO) for d in PAPER_DIRECTIONS]
        specs += [RunSpec(path, PAPER_DIRECTIONS[0], "kin", s, KIN, together=PAPER_DIRECTIONS) for s in KIN_SEEDS]
    return specs


def run(db: Path, workers: int) -> None:
    db.parent.mkdir(parents=True, exist_ok=True)
    store = Store(db)
    with executor(workers, None) as pool, one_blas_thread():
        for spec in runs():
            label = spec.label()
            progress = Progress(on_update=lambda p, label=label, n=spec.evaluations: _progress(label, n, p))
            learn_together(spec, store, pool, progress)
    store.close()


def _progress(label: str, budget: int, progress: Progress) -> None:
    if progress.done % 10 == 0 or progress.done == budget:
        print(f"{label}: {progress.done} of {budget}, best {progress.best:.3f}", flush=True)


def export(db: Path) -> None:
    store = Store(db)
    ids = [view.run_id for spec in runs() for view in spec.views() if store.evaluations(view.run_id)]
    print(export_runs(store, EXPORT, ids, trajectories=False))
    store.close()


def table(db: Path) -> list[str]:
    """Per case: BO at 300, kin at 50 and 100 (the mean of its seeds); then the goal's median and cases ahead."""
    data = curves(db)
    lines = ["| body | direction | bo @300 | kin x5 @50 / @100 (seeds) |", "| --- | --- | --- | --- |"]
    ours, theirs = [], []
    for name in names():
        for d in PAPER_DIRECTIONS:
            bo, kin = data.get((name, d, "bo"), []), data.get((name, d, "kin x5"), [])
            lines.append(f"| {name} | {d:+g} | {_cell(bo, (BO,))} | {_cell(kin, (50, KIN), seeds=True)} |")
            if _complete(bo, BO) and len(kin) == len(KIN_SEEDS) and _complete(kin, KIN):
                ours.append(statistics.fmean(at(r["fitness"], KIN) for r in kin))
                theirs.append(at(bo[0]["fitness"], BO))
    if ours:
        lines.append(
            f"kin x5 at {KIN} in total against BO at {BO} per direction, {len(ours)} cases: median "
            f"{statistics.median(ours):.2f} against {statistics.median(theirs):.2f}, ahead in "
            f"{sum(a > b for a, b in zip(ours, theirs))} of {len(ours)}"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("bodies", "run", "export", "table"))
    parser.add_argument("--db", type=Path, default=ROOT / "newborns" / "newborns.sqlite")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    if args.action == "bodies":
        bodies()
    elif args.action == "run":
        run(args.db, args.workers)
    elif args.action == "export":
        export(args.db)
    else:
        print("\n".join(table(args.db)))


if __name__ == "__main__":
    main()
