"""What a run's numbers depend on beyond what was asked for: recorded with the run, checked on resume.

A run's id is a hash of what the user asked for (body, direction, learner, settings, seed, duration, module set
name), so that the same command resumes it. Everything else that decides its numbers is its identity, recorded
with the run part by part (`run_identity`):
  - the body's modules as loaded (a suite body's file can change under the same name and fingerprint);
  - the module set's content as loaded (not its name);
  - the simulator settings: every field of the `SimConfig` evaluations use, so fields added later count;
  - the simulator's code: every robotctl module a worker's `run_task` imports, followed through their imports
    (lazy ones too, so a module added later is counted once it is imported), hashed file by file;
  - the learner's code: its module and what it imports, the learners' shared `__init__`, the data files it
    reads, and the driver's replay (`run`), which decides what the learner is told;
  - the versions of Python and of every library that code imports (pybullet, numpy, scipy; cma, neat-python).
A run whose stored evaluations were made under another identity, or before identities were recorded, is not
resumed (`check_stored`): new evaluations would be mixed with ones another simulator or learner made.

A worker checks its own identity (computed once per process, when it first evaluates: what it imported then is
what it runs) against the run's before every evaluation (`CheckedTask`): a Dask worker with another pybullet,
checkout or module file refuses instead of contributing.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import os
import platform
import socket
import sys
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from importlib.metadata import PackageNotFoundError, packages_distributions, version
from pathlib import Path

from ...core.body import Body
from ...core.errors import RunChanged
from ...core.modules import load_module_set
from ..learners import DATA_FILES, learner_class
from .task import EvaluationTask, run_task, sim_config

ROOT = Path(__file__).resolve().parents[2]  # holds core/, sim/, ...: robotctl.<part>.<module> is <part>/<module>.py
EVALUATION = "robotctl.sim.learning.task"  # what a worker runs; its imports make an evaluation
LEARNERS_PACKAGE = "robotctl.sim.learners"
DRIVER = "robotctl.sim.learning.run"

# Each part: how a message names it, and whether a message shows its old and new values (not for hashes).
PARTS = {
    "body": ("the body's modules", False),
    "module specs": ("the module specs", True),
    "simulator settings": ("the simulator settings", True),
    "simulator code": ("the simulator's code", False),
    "simulator libraries": ("the simulator's libraries", True),
    "learner code": ("the learner's code", False),
    "learner libraries": ("the learner's libraries", True),
}
_MISSING = object()


def run_identity(body: Body, modules: str | None, learner: str) -> dict:
    """Every part of a run's identity, as JSON data (comparable with what the database gives back)."""
    return {
        "body": _digest(json.dumps(asdict(body)["modules"]).encode()),
        **evaluation_identity(modules),
        **learner_identity(learner),
    }


def evaluation_identity(modules: str | None) -> dict:
    """The parts an evaluation depends on: what a worker computes for itself."""
    files, libraries = _closure(EVALUATION)
    specs = asdict(load_module_set(modules))
    del specs["description"]  # prose: no number depends on it
    return _json(
        {
            "module specs": specs,
            "simulator settings": asdict(sim_config(modules)),
            "simulator code": _hashes(files),
            "simulator libraries": {"python": platform.python_version(), **_versions(libraries)},
        }
    )


def learner_identity(learner: str) -> dict:
    """The parts the learner's proposals depend on (the driver runs it)."""
    files, libraries = _closure(learner_class(learner).__module__)
    package = _file(LEARNERS_PACKAGE)
    shared = [package, _file(DRIVER), *(package.parent / name for name in DATA_FILES.get(learner, ()))]
    return _json({"learner code": _hashes([*files, *shared]), "learner libraries": _versions(libraries)})


def changes(old: dict, new: dict) -> list[str]:
    """The parts that differ, each with what in it differs: "the simulator's libraries (pybullet 3.2.5 -> 3.2.6)"."""
    found = []
    for part in [*PARTS, *sorted(set(old) - set(PARTS)), *sorted(set(new) - set(PARTS) - set(old))]:
        before, after = old.get(part, _MISSING), new.get(part, _MISSING)
        if before != after:
            words, show_values = PARTS.get(part, (part, False))
            details = _differences(before, after, show_values)
            found.append(f"{words} ({', '.join(details)})" if details else words)
    return found


def check_stored(run_id: str, label: str, stored: dict | None, current: dict, count: int) -> None:
    """Refuse to resume a run whose `count` stored evaluations were made under another identity than `current`,
    or before identities were recorded (`stored` None): they cannot be mixed with new ones. With nothing stored
    there is nothing to mix."""
    if count == 0 or stored == current:
        return
    evaluations = f"{count} stored evaluation{'' if count == 1 else 's'}"
    if stored is None:
        raise RunChanged(
            f"run {run_id} ({label}): its {evaluations} predate the record of what made them (module specs, simulator "
            f"settings and code, learner code, library versions), so they cannot be checked against this simulator and "
            f"learner and are not resumed: start the run afresh in another database (--db other.sqlite)"
        )
    raise RunChanged(
        f"run {run_id} ({label}): {_listing(changes(stored, current))} changed since the run began; its "
        f"{evaluations} were made before and are not mixed with new ones: start the run afresh in another database "
        "(--db other.sqlite), or resume it with the code, settings and libraries it began with"
    )


@dataclass(frozen=True)
class CheckedTask:
    """`run_task` on a worker that evaluates as the run's identity says, refused on one that does not: one run's
    evaluations, wherever they are computed, come from one simulator."""

    run_id: str
    identity: dict  # the run's

    def __call__(self, task: EvaluationTask) -> dict:
        mine = _worker_identity(task.modules)
        expected = {part: self.identity.get(part, _MISSING) for part in mine}
        if expected != mine:
            raise RunChanged(
                f"worker {socket.gethostname()}:{os.getpid()} does not evaluate as run {self.run_id} does: "
                f"{_listing(changes(expected, mine))} differ (the run's -> this worker's); it contributes nothing: "
                f"give every worker the driver's installation"
            )
        return run_task(task)


_worker_identity = functools.cache(evaluation_identity)  # once per worker process: the code it has imported


def _listing(items: list[str]) -> str:
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} and {items[-1]}"


def _differences(old: object, new: object, show_values: bool, name: str = "") -> list[str]:
    """What differs between two values of a part, by dotted name ("hinge.torque 0.9 -> 1.1", "sim/urdf.py")."""
    if isinstance(old, dict) and isinstance(new, dict):
        return [
            detail
            for key in sorted(set(old) | set(new))
            if old.get(key, _MISSING) != new.get(key, _MISSING)
            for detail in _differences(old.get(key, _MISSING), new.get(key, _MISSING), show_values, f"{name}{key}.")
        ]
    name = name.removesuffix(".")
    if not name:  # the part is one value (a hash), or absent on one side
        return []
    if old is _MISSING or new is _MISSING:
        return [f"{name} {'added' if old is _MISSING else 'removed'}"]
    scalars = all(isinstance(v, (str, int, float, bool)) or v is None for v in (old, new))
    return [f"{name} {old} -> {new}" if show_values and scalars else name]


@functools.cache
def _closure(root: str) -> tuple[tuple[Path, ...], tuple[str, ...]]:
    """The files of robotctl module `root` and of every robotctl module it imports, at any depth of the file and
    transitively, and the third-party packages they import (top-level names)."""
    files: list[Path] = []
    libraries: set[str] = set()
    todo = [root]
    while todo:
        name = todo.pop()
        path = _file(name)
        if path is None or path in files:  # an imported name that is not a module, or one seen already
            continue
        files.append(path)
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = package.rsplit(".", node.level - 1)[0] if node.level else ""
                module = ".".join(filter(None, [base, node.module]))
                targets = [module, *(f"{module}.{alias.name}" for alias in node.names)]  # `from . import x`: a module
            else:
                continue
            for target in targets:
                top = target.partition(".")[0]
                if top == "robotctl":
                    todo.append(target)
                elif top not in sys.stdlib_module_names:
                    libraries.add(top)
    return tuple(sorted(files)), tuple(sorted(libraries))


def _file(module: str) -> Path | None:
    """The source file of robotctl module `module`, or None if there is no such module."""
    base = ROOT.joinpath(*module.split(".")[1:])
    return next((path for path in (base.with_suffix(".py"), base / "__init__.py") if path.is_file()), None)


def _hashes(files: Iterable[Path]) -> dict[str, str]:
    return {path.relative_to(ROOT).as_posix(): _source_digest(path) for path in files}


def _source_digest(path: Path) -> str:
    return _digest(path.read_bytes())


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()[:16]


def _versions(libraries: tuple[str, ...]) -> dict[str, str]:
    """The installed version of each distribution providing these top-level packages."""
    providers = _providers()
    return {dist: _version(dist) for top in libraries for dist in providers.get(top, [top])}


@functools.cache
def _providers() -> dict[str, list[str]]:
    return packages_distributions()


def _version(distribution: str) -> str:
    try:
        return version(distribution)
    except PackageNotFoundError:
        return "unknown"


def _json(data: dict) -> dict:
    """As the database gives it back (tuples as lists), so that a stored identity compares equal."""
    return json.loads(json.dumps(data))
