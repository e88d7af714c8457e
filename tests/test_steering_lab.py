"""The camera in the loop, end to end in the virtual lab: a closed-loop trial and `walk --to` (slow tier)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from support import ROOT, kill_lab, start_lab

from robotctl.core.body import load_body
from robotctl.core.controller import load_controller
from robotctl.core.steering import Steering
from robotctl.host.cli import cli
from robotctl.sim.closed_loop import ClosedLoop
from robotctl.sim.simulator import evaluate

pytestmark = pytest.mark.slow


def steered_gaits(folder: Path) -> list[Path]:
    """spider9's shipped gaits with the gains of its sides: +0.15 on the left hinges turns every one of them left
    (docs/steering.md)."""
    paths = []
    for gait in sorted((ROOT / "examples" / "gaits" / "spider9").glob("*.json")):
        controller = load_controller(gait)
        side = [0.15 * float(np.sign(o.cell[1])) for o in controller.topology.oscillators]
        path = folder / f"steered{gait.name}"
        replace(controller, steering=Steering(tuple(side))).save(path)
        paths.append(path)
    return paths


def test_a_closed_loop_trial_in_the_lab_records_its_steering(tmp_path, monkeypatch):
    folder = tmp_path / "lab"
    lab = start_lab(folder)
    try:
        monkeypatch.chdir(folder)
        runner = CliRunner()
        gaits = steered_gaits(tmp_path)
        forward = next(p for p in gaits if p.name == "steered+0.json")
        assert runner.invoke(cli, ["upload", "spider9", str(forward)]).exit_code == 0
        result = runner.invoke(
            cli, ["trial", "spider9", "--direction", "0", "--duration", "12", "--rest", "1", "--closed-loop", "--json"]
        )
        assert result.exit_code == 0, result.output
        (trial,) = json.loads(result.stdout)
        trial_folder = Path(trial["folder"])
        summary = json.loads((trial_folder / "summary.json").read_text())
        lines = (trial_folder / "steering.csv").read_text().splitlines()
        ticking = [line.split(",") for line in lines[1:] if line.split(",")[3]]
        assert lines[0] == "frame_t,sent_t,signal,trial_s" and len(ticking) > 50  # about 15 a second for 12 s
        assert any(abs(float(row[2])) > 0.05 for row in ticking)  # it steered
        loop = summary["closed_loop"]
        assert loop["signals"] == len(lines) - 1 and loop["frame_to_signal_ms"]["p99"] < 100
        # the lab's loop steers as the simulator's does, the same gait on the nominal robot (gap none): 12 s of
        # spider9 +0 are its first lurch sideways and the turn back, so the figures, not a straight line, agree
        sim = evaluate(load_body("spider9"), load_controller(forward), duration=12.0, loop=ClosedLoop())
        assert abs(summary["score"]["deviation_deg"] - sim.score.deviation_deg) < 8
        rate = load_controller(forward).rate_hz
        pairs = [(float(s), sim.steering[int(float(t) * rate)]) for *_, s, t in ticking]
        hard = [lab * sim_u > 0 for lab, sim_u in pairs if abs(sim_u) > 0.5]  # where the simulator steers hard
        assert len(hard) > 30 and np.mean(hard) > 0.8, "the lab's signal and the simulator's disagree"
    finally:
        kill_lab(lab, folder)


def test_walk_takes_spider9_to_a_point_and_stops_it_there(tmp_path, monkeypatch):
    folder = tmp_path / "lab"
    lab = start_lab(folder)
    try:
        monkeypatch.chdir(folder)
        runner = CliRunner()
        for gait in steered_gaits(tmp_path):
            assert runner.invoke(cli, ["upload", "spider9", str(gait)]).exit_code == 0
        off = runner.invoke(cli, ["walk", "spider9", "--to", "40,0"])
        assert off.exit_code == 1 and "is off the arena" in off.output  # refused before anything moves
        # the radius is the command's, not the benchmark's 10 cm: spider9 with its sides' gains passes this point
        # 0.3 m off (docs/steering.md: how near the walks get); what is tested here is the walk itself
        walk = ["walk", "spider9", "--to", "1.2,0.4", "--radius", "0.4", "--leg-timeout", "45", "--json"]
        result = runner.invoke(cli, walk)
        assert result.exit_code == 0, result.output
        walked = json.loads(result.stdout)
        (leg,) = walked["legs"]
        assert leg["reached"] and leg["end_distance_m"] <= 0.4 and leg["seconds"] < 45 and leg["controller"] == "d20"
        assert (Path(walked["folder"]) / "walk.png").is_file()
    finally:
        kill_lab(lab, folder)
