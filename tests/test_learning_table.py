"""scripts/learning_table.py: the table, its goals and its figures from what a database holds."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from robotctl.sim.learning.store import Store
from robotctl.sim.learning.transfer import merge_runs

SCRIPTS = Path(__file__).resolve().parent.parent / "scripts"


def load(name: str):
    """scripts/NAME.py as it runs: its folder first on the path, where it finds the module beside it."""
    with pytest.MonkeyPatch.context() as patch:
        patch.syspath_prepend(str(SCRIPTS))
        spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def table():
    return load("learning_table")


@pytest.fixture(scope="module")
def rendering():
    return load("learning_table_rendering")


def add_run(
    store: Store, name: str, body: str, direction: float, learner: str, seed: int, fitness, together=None
) -> None:
    config = {
        "body": body,
        "fingerprint": "f",
        "direction": direction,
        "learner": learner,
        "seed": seed,
        "duration": 60.0,
    }
    if together:
        config["together"] = together
    store.ensure_run(name, config, len(fitness))
    store.add_evaluations(
        [
            (
                name,
                i,
                [0.5],
                {
                    "weights": [0.0],
                    "fitness": f,
                    "speed": 2.0 * f,
                    "deviation": 5.0 / (1 + f),
                    "wall_s": 1.0,
                    "worker": "w",
                },
            )
            for i, f in enumerate(fitness)
        ]
    )


def ramp(top: float, n: int) -> list[float]:
    return [top * (i + 1) / n for i in range(n)]


def test_the_table_gives_each_learners_checkpoints_the_goals_and_what_is_missing(table, tmp_path):
    store = Store(tmp_path / "t.sqlite")
    for direction in (0.0, -40.0):
        add_run(store, f"bo{direction}", "spider9", direction, "bo", 0, ramp(3.0, 300))
        add_run(store, f"hn{direction}", "spider9", direction, "hyperneat", 0, ramp(2.0, 300))
        for seed, top in ((0, 3.3), (1, 3.5)):
            add_run(store, f"tu{direction}{seed}", "spider9", direction, "turbo", seed, ramp(top, 300))
        add_run(
            store,
            f"x5{direction}",
            "spider9",
            direction,
            "turbo",
            0,
            ramp(3.6, 600),
            together=[40.0, 20.0, 0.0, -20.0, -40.0],
        )
        for seed, top in ((0, 2.0), (1, 3.0)):  # kin x5: 100 evaluations, the mean of its seeds 1.25 at 50, 2.5 at 100
            add_run(
                store,
                f"kin{direction}{seed}",
                "spider9",
                direction,
                "kin",
                seed,
                ramp(top, 100),
                together=[40.0, 20.0, 0.0, -20.0, -40.0],
            )
    add_run(store, "half", "gecko7", 0.0, "bo", 0, ramp(1.0, 120))  # a case under way
    add_run(store, "cm", "spider9", 0.0, "cmaes", 0, ramp(2.4, 300))
    store.close()
    out = tmp_path / "docs" / "learning-table.md"
    out.parent.mkdir()
    table.write(tmp_path / "t.sqlite", out)
    text = out.read_text()
    # bo climbs linearly to 3.0 at 300: 0.50 at 50, 1.00 at 100; turbo's seeds' mean (3.4 at 300)
    assert (
        "| spider9 | +0 | 0.50 / 1.00 / 3.00 | 0.33 / 0.67 / 2.00 | 0.57 / 1.13 / 3.40 (2) | 0.60 / 1.80 / 3.60 "
        "| 1.25 / 2.50 (2) | 6.80, 1.1 |" in text
    )
    assert "| gecko7 | +0 | 0.42 / 0.83 / - | - | - | - | - |" in text
    assert (
        "- kin x5 at 100 in total against the paper's BO at 300 per direction: median 2.50 against 3.00, ahead in 0 "
        "of 2 (goal: the median, and 35 of 45)" in text
    )
    assert "- kin x5 at 50 in total against HyperNEAT at 50: median 1.25 against 0.33, ahead in 2 of 2" in text
    assert (
        "on the mean: 1.250 against 0.333, ahead on the mean, too few to test (ahead in 2 of 2 cases; per body" in text
    )
    assert "on the mean over the 2 complete cases of 45" in text
    assert (
        "- turbo at 100 evaluations against the paper's BO at 300: 1.133 against 3.000, behind on the mean, too few "
        "to test (ahead in 0 of 2 cases)" in text
    )
    # two cases are too few for a signed-rank test: ahead on the mean, not shown to be significant
    assert "- turbo at 300 against BO at 300: 3.400 against 3.000, ahead on the mean, too few to test" in text
    # the together run's unit is the body: one here, whatever its two cases say
    assert (
        "- equal trials per direction: turbo x5 at 300 in total against BO at 300 (2 cases, one x5 run per body): "
        "1.800 against 3.000, behind on the mean, too few to test (ahead in 0 of 2 cases; per body ahead on 0 of 1)"
        in text
    )
    assert "turbo x5 at 600 in total against BO at 300 per direction (2 cases, one x5 run per body): 3.600" in text
    assert "deviation <= 10 deg and speed >= 1 m/min (turbo's final controllers, each seed's): met" in text
    assert "43 of 45 cases" in text and "gecko7 +0" in text.split("Not measured yet")[1]
    assert "| spider9 | +0 | 0.40 / 0.80 / 2.40 | 0.57 / 1.13 / 3.40 (2) | 0.50 / 1.00 / 3.00 |" in text
    assert (
        "Mean over the 1 complete cases at 50 / 100 / 300: cmaes 0.40 / 0.80 / 2.40; turbo 0.57 / 1.13 / 3.40; "
        "bo 0.50 / 1.00 / 3.00." in text
    )
    assert (out.parent / "learning-table" / "spider9.png").stat().st_size > 10_000
    assert "![gecko7](learning-table/gecko7.png)" in text


def test_a_goal_is_met_when_ahead_significantly_and_level_is_a_tie(rendering):
    def runs(top: float, n: int = 300) -> list[dict]:
        return [{"fitness": np.asarray(ramp(top, n)), "speed": np.full(n, 2.0), "deviation": np.full(n, 5.0)}]

    ahead = [
        ("spider9", d, {"bo": runs(3.0), "hyperneat": runs(3.0), "turbo": runs(3.0 + d / 100), "turbo x5": []})
        for d in range(1, 7)
    ]
    lines = rendering._goals(ahead, 45)
    assert (
        "- turbo at 300 against BO at 300: 3.035 against 3.000, met (ahead in 6 of 6 cases, Wilcoxon across cases "
        "p = 0.031)" in lines
    )
    level = [(b, d, {**row, "turbo": runs(3.0)}) for b, d, row in ahead]
    assert "- turbo at 300 against BO at 300: 3.000 against 3.000, a tie (ahead in 0 of 6 cases)" in rendering._goals(
        level, 45
    )
    mixed = [(b, d, {**row, "turbo": runs(3.0 + (d / 100 if d % 2 else -d / 100))}) for b, d, row in ahead]
    assert (
        "2.995 against 3.000, a tie (the difference is not significant) (ahead in 3 of 6 cases"
        in (rendering._goals(mixed, 45)[2])
    )
    x5 = {"fitness": np.asarray(ramp(3.6, 600)), "speed": np.full(600, 2.0), "deviation": np.full(600, 5.0)}
    bodies = [(f"body{k}", 0.0, {**row, "turbo x5": [x5]}) for k, (_, _, row) in enumerate(ahead)]
    assert (
        "- turbo x5 at 600 in total against BO at 300 per direction (6 cases, one x5 run per body): 3.600 against "
        "3.000, met (ahead in 6 of 6 cases; per body ahead on 6 of 6, sign test across bodies p = 0.031)"
    ) in rendering._goals(bodies, 45)
    crooked = {"fitness": np.asarray(ramp(3.0, 300)), "speed": np.full(300, 2.5), "deviation": np.full(300, 12.0)}
    one_seed_off = [("spider9", 0.0, {**ahead[0][2], "turbo": [*runs(3.0), crooked]})]  # the mean, 8.5 deg, would pass
    assert rendering._goals(one_seed_off, 45)[-1] == (
        "- every case deviation <= 10 deg and speed >= 1 m/min (turbo's final controllers, "
        "each seed's): missed in 1: spider9 +0 (2.00 m/min 5.0 deg, 2.50 m/min 12.0 deg)"
    )


def test_status_counts_each_parts_evaluations_and_the_core_hours_left(table, tmp_path):
    store = Store(tmp_path / "t.sqlite")
    add_run(store, "bo", "spider9", 0.0, "bo", 0, ramp(3.0, 300))
    add_run(store, "hn", "spider9", 0.0, "hyperneat", 0, ramp(2.0, 120))
    add_run(store, "tu", "spider9", 40.0, "turbo", 1, ramp(3.0, 50))
    for direction in (40.0, 20.0):  # a together run: its evaluations stored once per direction, counted once
        add_run(
            store,
            f"x5{direction}",
            "spider9",
            direction,
            "turbo",
            0,
            ramp(3.6, 80),
            together=[40.0, 20.0, 0.0, -20.0, -40.0],
        )
    store.close()
    lines = table.status(tmp_path / "t.sqlite")
    spider9 = next(line for line in lines if line.startswith("spider9"))
    assert (
        "baselines  420/3000  cmaes    0/1500  turbo   50/3000  together   80/600  kin    0/200  1.00 s per evaluation"
        in spider9
    )
    # every other body: all its evaluations, at spider9's 1.00 s for 8 hinges scaled to its own hinges;
    # cmaes on gecko7 too
    assert (
        "spider17  baselines    0/3000  turbo    0/3000  together    0/600  kin    0/200  2.00 s per evaluation "
        "(estimated)" in lines
    )
    left = 9 * 6800 + 2 * 1500 - 420 - 50 - 80
    hours = (8300 - 550) + 8300 * 6 / 8 + sum(6800 * hinges / 8 for hinges in (8, 10, 11, 12, 16, 16, 16))
    assert lines[-1] == f"left: {left} evaluations, about {hours / 3600:.1f} core-hours"


def test_a_case_is_complete_only_when_every_seed_is(table, tmp_path):
    store = Store(tmp_path / "t.sqlite")
    add_run(store, "bo", "spider9", 0.0, "bo", 0, ramp(3.0, 300))
    add_run(store, "hn", "spider9", 0.0, "hyperneat", 0, ramp(2.0, 300))
    add_run(store, "tu0", "spider9", 0.0, "turbo", 0, ramp(3.3, 300))
    add_run(store, "tu1", "spider9", 0.0, "turbo", 1, ramp(3.5, 299))  # seed 1 one evaluation short
    store.close()
    out = tmp_path / "learning-table.md"
    table.write(tmp_path / "t.sqlite", out)
    text = out.read_text()
    assert "No case is complete yet" in text and "nan" not in text


def test_the_export_is_one_file_per_body_and_merges_back_whole(table, tmp_path):
    store = Store(tmp_path / "t.sqlite")
    add_run(store, "bo", "spider9", 0.0, "bo", 0, ramp(3.0, 30))
    add_run(store, "hn", "gecko7", 20.0, "hyperneat", 0, ramp(2.0, 20))
    store.close()
    table.export(tmp_path / "t.sqlite", tmp_path / "out")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["gecko7.jsonl.gz", "spider9.jsonl.gz"]
    fresh = Store(tmp_path / "fresh.sqlite")
    for path in sorted((tmp_path / "out").iterdir()):
        merge_runs(fresh, path)
    assert sorted((r["id"], len(fresh.evaluations(r["id"]))) for r in fresh.runs()) == [("bo", 30), ("hn", 20)]
    fresh.close()


def test_run_all_takes_every_piece_smallest_body_first_and_cmaes_on_the_two_smallest_only(table, tmp_path, monkeypatch):
    commands = []
    monkeypatch.setattr(table.subprocess, "run", lambda command, **kwargs: commands.append(command))
    table.run("all", tmp_path / "t.sqlite", 1)
    pieces = [
        (c[c.index("--learners") + 1], c[c.index("--bodies") + 1], c[c.index("--directions") + 1]) for c in commands
    ]
    assert pieces[:6] == [("bo,hyperneat", "gecko7", d) for d in ("40", "20", "0", "-20", "-40")] + [
        ("cmaes", "gecko7", "40")
    ]
    assert pieces[14] == ("turbo", "gecko7", "-40") and pieces[15] == ("turbo", "gecko7", "40,20,0,-20,-40")
    assert "--together" in commands[15] and "--together" not in commands[14]
    assert pieces[16] == ("kin", "gecko7", "40,20,0,-20,-40") and "--together" in commands[16]
    assert commands[16][commands[16].index("--evaluations") + 1] == "100"
    assert len(pieces) == 9 * (5 + 5 + 1 + 1) + 2 * 5
    assert {body for learners, body, _ in pieces if learners == "cmaes"} == {"gecko7", "spider9"}


def test_a_run_skips_the_pieces_done_and_those_another_run_holds(table, tmp_path, monkeypatch):
    """Two `run`s on one database share the work: a piece whose claim another holds is left to it, and the
    claim is held while the piece runs."""
    import fcntl

    db = tmp_path / "t.sqlite"
    store = Store(db)
    add_run(store, "bo", "gecko7", 40.0, "bo", 0, ramp(3.0, 300))
    add_run(store, "hn", "gecko7", 40.0, "hyperneat", 0, ramp(2.0, 300))
    add_run(store, "bo20", "gecko7", 20.0, "bo", 0, ramp(3.0, 300))  # hyperneat not yet: +20 is not done
    store.close()
    claims = tmp_path / "t.sqlite.claims"
    claims.mkdir()
    other = (claims / "baselines-gecko7-+20").open("a")  # another run's claim
    fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
    ran = []

    def experiment(command, **kwargs):
        ran.append(command[command.index("--directions") + 1])
        with (claims / f"baselines-gecko7-{float(ran[-1]):+g}").open("a") as mine, pytest.raises(BlockingIOError):
            fcntl.flock(mine, fcntl.LOCK_EX | fcntl.LOCK_NB)  # held by the run while its experiment runs

    monkeypatch.setattr(table.subprocess, "run", experiment)
    table.run("baselines:gecko7", db, 1)
    assert ran == ["0", "-20", "-40"]
    other.close()
    ran.clear()
    table.run("baselines:gecko7", db, 1)
    assert ran == ["20", "0", "-20", "-40"]  # released: taken up (the fake experiment stored nothing)
