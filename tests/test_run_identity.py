"""A run's identity - what its numbers depend on beyond its configuration: the body's modules, the module specs,
the simulator settings and code, the learner's code, library versions - is recorded with the run. Resuming under
another one, or a run stored before identities were recorded, is refused naming what changed, and nothing is
written; a worker that evaluates differently contributes nothing; an unchanged rerun resumes as before."""

import dataclasses
import shutil
import sqlite3
from importlib.metadata import version
from pathlib import Path

import pytest
from click.testing import CliRunner

import robotctl.sim.simulator as simulator
from robotctl.core.body import load_body
from robotctl.core.errors import RunChanged
from robotctl.host.cli import cli
from robotctl.sim.learning import identity
from robotctl.sim.learning.executors import executor
from robotctl.sim.learning.experiment import Grid, run_experiment
from robotctl.sim.learning.identity import check_stored, run_identity
from robotctl.sim.learning.run import RunSpec, learn
from robotctl.sim.learning.store import Store

SPEC = RunSpec("spider9", 0.0, "bo", seed=1, evaluations=3, duration=1.0, settings={"initial_samples": 2})
LEARN = [
    "learn",
    "spider9",
    "--direction",
    "0",
    "--learner",
    "bo",
    "--seed",
    "1",
    "--set",
    "initial_samples=2",
    "--duration",
    "1",
    "--workers",
    "1",
]  # SPEC on the command line
PYBULLET, SCIPY = version("pybullet"), version("scipy")


class NoPool:
    def submit(self, *args, **kwargs):
        raise AssertionError("a refused run must not evaluate")


def run(spec: RunSpec, db: Path):
    store = Store(db)
    with executor(1, None) as pool:
        best = learn(spec, store, pool)
    store.close()
    return best


def contents(db: Path) -> tuple[list, list]:
    """Every run (budget, identity, finished) and every evaluation."""
    with sqlite3.connect(db) as con:
        return (
            con.execute("SELECT id, budget, identity, finished FROM runs ORDER BY id").fetchall(),
            con.execute("SELECT * FROM evaluations ORDER BY run_id, idx").fetchall(),
        )


@pytest.fixture(scope="module")
def stored(tmp_path_factory) -> Path:
    """A database holding SPEC run to its budget of 3 evaluations."""
    db = tmp_path_factory.mktemp("stored") / "r.sqlite"
    run(SPEC, db)
    return db


@pytest.fixture
def db(stored, tmp_path) -> Path:
    """A copy of the stored run's database, for a test to resume."""
    return Path(shutil.copy(stored, tmp_path / "r.sqlite"))


def _other_module_specs(monkeypatch):
    real = identity.load_module_set
    monkeypatch.setattr(identity, "load_module_set", lambda name=None: dataclasses.replace(real(name), friction=0.8))


def _a_setting_added(monkeypatch):
    @dataclasses.dataclass(frozen=True)
    class Later(simulator.SimConfig):  # as a servo model added to SimConfig later would be
        servo_model: str = "ideal"

    monkeypatch.setattr(simulator, "SimConfig", Later)


def _a_setting_changed(monkeypatch):
    monkeypatch.setattr(
        simulator,
        "SimConfig",
        dataclasses.make_dataclass(
            "Changed",
            [("physics_hz", float, dataclasses.field(default=240.0))],
            bases=(simulator.SimConfig,),
            frozen=True,
        ),
    )


def _edited(name: str):
    def patch(monkeypatch):
        real = identity._source_digest
        monkeypatch.setattr(identity, "_source_digest", lambda path: "edited" if path.name == name else real(path))

    return patch


def _other_version(library: str):
    def patch(monkeypatch):
        real = identity._version
        monkeypatch.setattr(identity, "_version", lambda dist: "0.0" if dist == library else real(dist))

    return patch


CHANGES = {  # a change -> what the refusal says changed
    "module-specs": (_other_module_specs, "the module specs (friction 1.0 -> 0.8) changed"),
    "setting-added": (_a_setting_added, "the simulator settings (servo_model added) changed"),
    "setting-changed": (_a_setting_changed, "the simulator settings (physics_hz 200.0 -> 240.0) changed"),
    "simulator-code": (_edited("simulator.py"), "the simulator's code (sim/simulator.py) changed"),
    "geometry-code": (_edited("geometry.py"), "the simulator's code (core/geometry.py) changed"),
    "learner-code": (_edited("bayesian.py"), "the learner's code (sim/learners/bayesian.py) changed"),
    "driver-code": (_edited("run.py"), "the learner's code (sim/learning/run.py) changed"),
    "pybullet": (_other_version("pybullet"), f"the simulator's libraries (pybullet {PYBULLET} -> 0.0) changed"),
    "scipy": (
        _other_version("scipy"),
        f"the simulator's libraries (scipy {SCIPY} -> 0.0) and the learner's libraries (scipy {SCIPY} -> 0.0) changed",
    ),
}


@pytest.mark.parametrize("change", CHANGES, ids=list(CHANGES))
def test_a_resume_after_a_change_is_refused_naming_it_and_writes_nothing(db, monkeypatch, change):
    patch, said = CHANGES[change]
    before = contents(db)
    patch(monkeypatch)
    with pytest.raises(RunChanged) as refused:
        learn(dataclasses.replace(SPEC, evaluations=5), Store(db), NoPool())  # a larger budget: not raised either
    message = str(refused.value)
    assert message.startswith(
        f"run {SPEC.run_id} ({SPEC.label()}): {said} since the run began; its 3 stored evaluations"
    )
    assert "--db other.sqlite" in message and "\n" not in message
    assert contents(db) == before


def test_an_unchanged_rerun_resumes_as_before(db, tmp_path):
    resumed = run(dataclasses.replace(SPEC, evaluations=4), db)  # BO's replay, then one more proposal
    straight_db = tmp_path / "straight.sqlite"
    straight = run(dataclasses.replace(SPEC, evaluations=4), straight_db)
    assert results(db) == results(straight_db)
    assert resumed.weights.tolist() == straight.weights.tolist()
    assert resumed.provenance["evaluation"] == straight.provenance["evaluation"]
    assert Store(db).identity(SPEC.run_id) == run_identity(load_body(SPEC.body), None, "bo")


def results(db: Path) -> list[tuple]:
    """Each evaluation's index, point, weights, scores, trajectory and error (not its time or worker)."""
    return [row[1:12] for row in contents(db)[1]]


def test_a_run_stored_before_identities_were_recorded_is_refused(db):
    with sqlite3.connect(db) as con:  # the database as it was before: no identity column
        con.execute("ALTER TABLE runs DROP COLUMN identity")
    store = Store(db)  # gains the column, empty for the old run
    before = contents(db)
    with pytest.raises(RunChanged) as refused:
        learn(SPEC, store, NoPool())
    assert str(refused.value).startswith(
        f"run {SPEC.run_id} ({SPEC.label()}): its 3 stored evaluations predate the record of what made them"
    )
    assert "--db other.sqlite" in str(refused.value)
    assert contents(db) == before and before[0][0][2] is None


def test_with_nothing_stored_there_is_nothing_to_refuse():
    current = {"simulator code": {"sim/simulator.py": "new"}}
    check_stored("r", "label", None, current, 0)  # before identities were recorded, but nothing to mix
    check_stored("r", "label", {"simulator code": {"sim/simulator.py": "old"}}, current, 0)
    with pytest.raises(RunChanged, match=r"^run r \(label\): the simulator's code \(sim/simulator.py\) changed"):
        check_stored("r", "label", {"simulator code": {"sim/simulator.py": "old"}}, current, 1)


def test_an_experiments_resume_is_refused_the_same_way_before_any_run_starts(tmp_path, monkeypatch):
    grid = Grid(
        bodies=["spider9"],
        directions=[0.0],
        learners=["random"],
        repetitions=2,
        evaluations=2,
        duration=1.0,
        settings={"random": {"batch": 2}},
    )
    db = tmp_path / "e.sqlite"
    with executor(1, None) as pool:
        run_experiment(grid, Store(db), pool)
    before = contents(db)
    _other_version("pybullet")(monkeypatch)
    bigger = dataclasses.replace(grid, evaluations=4)
    with pytest.raises(RunChanged) as refused:
        run_experiment(bigger, Store(db), NoPool())
    first = bigger.runs()[0]
    assert str(refused.value).startswith(
        f"run {first.run_id} ({first.label()}): the simulator's libraries "
        f"(pybullet {PYBULLET} -> 0.0) changed since the run began; its 2 stored evaluations"
    )
    assert str(refused.value).endswith("(and 1 more of this experiment's runs likewise)")
    assert contents(db) == before


def test_learn_command_says_why_in_one_line(db, tmp_path, monkeypatch):
    before = contents(db)
    _edited("simulator.py")(monkeypatch)
    result = CliRunner().invoke(cli, [*LEARN, "--evaluations", "4", "--db", str(db), "-o", str(tmp_path / "best.json")])
    assert result.exit_code == 1
    assert result.output.splitlines() == [
        f"Error: run {SPEC.run_id} ({SPEC.label()}): the simulator's code (sim/simulator.py) changed since the "
        "run began; "
        "its 3 stored evaluations were made before and are not mixed with new ones: start the run afresh in another "
        "database (--db other.sqlite), or resume it with the code, settings and libraries it began with"
    ]
    assert contents(db) == before and not (tmp_path / "best.json").exists()


def test_a_worker_that_evaluates_differently_contributes_nothing(tmp_path, monkeypatch):
    """The driver here has another pybullet than its (spawned) worker, which refuses every evaluation."""
    spec = RunSpec("spider9", 0.0, "random", evaluations=2, duration=1.0, settings={"batch": 2})
    _other_version("pybullet")(monkeypatch)
    store = Store(tmp_path / "r.sqlite")
    with pytest.raises(RunChanged) as refused, executor(1, None) as pool:
        learn(spec, store, pool)
    assert str(refused.value).startswith("worker ")
    assert (
        f"does not evaluate as run {spec.run_id} does: the simulator's libraries (pybullet 0.0 -> {PYBULLET}) differ "
        "(the run's -> this worker's); it contributes nothing"
    ) in str(refused.value)
    assert store.evaluations(spec.run_id) == {}
