"""The virtual lab: the `lab` servo backend on the wire, the arena turning pulses into joint angles through the
hidden servo truth, and `robotctl lab` end to end (a real robotd walks a simulated spider9)."""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from support import ROOT, alive, kill_lab, start_lab, wait_until

from robotctl.core.body import load_body
from robotctl.core.contract import GetStatus, Start, TrialLog
from robotctl.core.errors import ConfigError
from robotctl.core.protocol import REPLY, REQUEST, Decoder, Frame, encode
from robotctl.firmware.servos import parse_backend
from robotctl.host.cli import cli

SPIDER9 = load_body("spider9")
WHERE = "robotd.toml"


def lab_table(port: int, robot: str = "spider9", **extra) -> dict:
    return {"type": "lab", "channels": list(range(8)), "address": f"127.0.0.1:{port}", "robot": robot, **extra}


class FakeArena:
    """A plain servo socket: answers hello (ok, or `refuse`), records every frame it is sent."""

    def __init__(self, refuse: str | None = None) -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.messages: list[dict] = []
        self.refuse = refuse
        self.connection: socket.socket | None = None
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        self.connection, _ = self.listener.accept()
        decoder = Decoder()
        with contextlib.suppress(OSError):  # closed by `close`
            while data := self.connection.recv(65536):
                for frame in decoder.feed(data):
                    assert isinstance(frame, Frame) and frame.kind == REQUEST
                    self.messages.append(frame.message)
                    if frame.message["cmd"] == "hello":
                        answer = {"ok": True} if self.refuse is None else {"ok": False, "error": self.refuse}
                        self.connection.sendall(encode(REPLY, answer))

    def close(self) -> None:
        if self.connection is not None:
            self.connection.shutdown(socket.SHUT_RDWR)
            self.connection.close()
        self.listener.close()


# --- the lab servo backend -------------------------------------------------------------------------------


def test_the_lab_backend_sends_hello_pulses_and_relax_frames():
    """The pulses as a PCA9685 at 50 Hz puts them out: whole counts of 20000 / 4096 us."""
    arena = FakeArena()
    bank = parse_backend(lab_table(arena.port), SPIDER9, WHERE).open()
    pulses = [1500.0 + 10 * i for i in range(8)]
    bank.write(pulses)
    bank.relax()
    bank.close()  # relaxes once more
    wait_until(lambda: len(arena.messages) == 4, timeout=30, what="4 frames")
    count = 20000 / 4096
    assert arena.messages == [
        {"cmd": "hello", "robot": "spider9", "hinges": 8},
        {"cmd": "pulses", "pulses": [round(p / count) * count for p in pulses]},
        {"cmd": "relax"},
        {"cmd": "relax"},
    ]
    assert arena.messages[1]["pulses"][:2] == [307 * count, 309 * count]  # 1499.02 and 1508.79 us
    arena.close()


def test_the_lab_backend_refuses_pulses_out_of_range_and_sends_nothing():
    arena = FakeArena()
    bank = parse_backend(lab_table(arena.port), SPIDER9, WHERE).open()
    for bad in (499.0, 2501.0, math.nan):
        with pytest.raises(ValueError, match=r"outside the lab servos' 500\.\.2500 us"):
            bank.write([1500.0] * 7 + [bad])
    with pytest.raises(ValueError, match="expected 8 pulse widths, got 7"):
        bank.write([1500.0] * 7)
    bank.sock.close()
    time.sleep(0.2)
    assert arena.messages == [{"cmd": "hello", "robot": "spider9", "hinges": 8}]
    arena.close()


def test_the_lab_backend_fails_as_an_os_error_once_the_arena_is_gone():
    arena = FakeArena()
    bank = parse_backend(lab_table(arena.port), SPIDER9, WHERE).open()
    wait_until(lambda: arena.messages, timeout=30, what="hello")
    arena.close()
    with pytest.raises(OSError, match="the lab arena at 127.0.0.1:.* is gone"):
        for _ in range(100):  # the first sends may still reach the closed socket's buffer
            bank.write([1500.0] * 8)
            time.sleep(0.01)
    bank.close()  # nothing left to relax: no error


@pytest.mark.parametrize(
    "change, message",
    [
        ({"frequency": 50.0}, r"robotd\.toml: unknown field 'driver\.frequency'"),
        ({"address": "127.0.0.1"}, r"robotd\.toml: field 'driver\.address': '127\.0\.0\.1' is not HOST:PORT"),
        (
            {"address": "127.0.0.1:70000"},
            r"robotd\.toml: field 'driver\.address': '127\.0\.0\.1:70000' is not HOST:PORT",
        ),
        ({"robot": " "}, r"robotd\.toml: field 'driver\.robot': ' ' is not the robot's name in the lab arena"),
        ({"channels": [0, 1, 2]}, r"robotd\.toml: field 'driver\.channels': 3 given, but body spider9 has 8 hinges"),
        (
            {"channels": [0, 1, 2, 3, 4, 5, 6, 16]},
            r"robotd\.toml: field 'driver\.channels': .* is not a servo board channel 0\.\.15",
        ),
    ],
)
def test_the_lab_backend_checks_its_keys(change, message):
    with pytest.raises(ConfigError, match=message):
        parse_backend({**lab_table(1234), **change}, SPIDER9, WHERE)


def test_the_lab_backend_names_the_key_when_the_arena_is_missing_or_refuses():
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ConfigError, match=r"field 'driver\.address': cannot reach the lab arena at 127\.0\.0\.1:\d+"):
        parse_backend(lab_table(port), SPIDER9, WHERE).open()
    arena = FakeArena(refuse="this socket is robot 'gecko7''s")
    with pytest.raises(
        ConfigError, match=r"field 'driver\.robot': the lab arena .* refused robot 'spider9': this socket is robot"
    ):
        parse_backend(lab_table(arena.port), SPIDER9, WHERE).open()
    arena.close()


# --- the arena ---------------------------------------------------------------------------------------------


def test_the_hidden_truth_is_seeded_and_none_without_a_gap():
    from robotctl.sim.as_built import GAPS, NONE, RobotTruth, ServoTruth, hidden_truth

    assert hidden_truth(8, 9, NONE, np.random.default_rng(1)) == RobotTruth((ServoTruth(),) * 8)
    truth = hidden_truth(8, 9, GAPS["default"], np.random.default_rng(1))
    assert (
        truth
        == hidden_truth(8, 9, GAPS["default"], np.random.default_rng(1))
        != hidden_truth(8, 9, GAPS["default"], np.random.default_rng(2))
    )
    assert (
        all(abs(t.neutral_error_us) <= 40 for t in truth.servos)
        and len({t.neutral_error_us for t in truth.servos}) == 8
    )
    assert [t.direction for t in truth.servos].count(-1) == 2
    assert 0.8 <= truth.friction_scale <= 1.2 and truth.friction_scale != 1.0
    assert len(truth.mass_scales) == 9 and all(0.95 <= m <= 1.05 for m in truth.mass_scales)


@pytest.mark.parametrize(
    "text, message",
    [
        (
            "deadband = 3\nbaklash_deg = 1\n",
            "unknown field 'baklash_deg': did you mean 'backlash_deg'? the fields are neutral_error_us, flipped_share, "
            "torque_speed_line, deadband_us, backlash_deg, latency_s, friction_spread, mass_spread",
        ),
        ("latency_s = -0.02\n", "field 'latency_s': -0.02 is not a finite number >= 0"),
        ("torque_speed_line = 1\n", "field 'torque_speed_line': 1 is not true or false"),
        ("mass_spread = 1.5\n", "field 'mass_spread': 1.5 is not a number in [0, 1)"),
    ],
)
def test_a_gap_file_is_checked_key_by_key(tmp_path, text, message):
    from robotctl.core.errors import FileFormatError
    from robotctl.sim.as_built import load_gap

    path = tmp_path / "gap.toml"
    path.write_text(text.replace("deadband = 3\n", "deadband_us = 3\n"))
    with pytest.raises(FileFormatError) as error:
        load_gap(str(path))
    assert str(error.value) == f"{path}: {message}"


def test_a_gap_file_overrides_the_defaults_and_an_unknown_name_is_refused(tmp_path):
    from robotctl.core.errors import SettingsError
    from robotctl.sim.as_built import GAPS, load_gap

    path = tmp_path / "gap.toml"
    path.write_text("neutral_error_us = 10\ntorque_speed_line = false\n")
    gap = load_gap(str(path))
    assert (
        gap.neutral_error_us == 10.0 and not gap.torque_speed_line and gap.backlash_deg == GAPS["default"].backlash_deg
    )
    with pytest.raises(SettingsError, match="gap 'defualt': expected default, none or a TOML file"):
        load_gap("defualt")


def test_the_gap_puts_the_servo_model_friction_and_masses_on_the_lab_body():
    """Default gap: the World runs the simulator's servo model with the gap's parts (a 4-us deadband is
    0.38 deg at 0.096 deg/us); the links weigh what the truth says; relaxed, no motor gives torque."""
    from robotctl.core.pulses import ServoMapping
    from robotctl.host.lab.world import LabWorld, RobotSpec
    from robotctl.sim.as_built import GAPS, hidden_truth

    gap = GAPS["default"]
    truth = hidden_truth(8, 9, gap, np.random.default_rng(3))
    lab = LabWorld([RobotSpec("spider9", SPIDER9, (ServoMapping(1500.0, 800.0, 2200.0, 0.096),) * 8, truth, gap)])
    world = lab.robots["spider9"].world
    assert world.servos is not None and world.servos.deadband == pytest.approx(math.radians(4 * 0.096))
    assert world.servos.delay == 4 and world.servos.half_play == pytest.approx(math.radians(0.5)) and world.servos.line
    c = world.client
    masses = [c.getDynamicsInfo(world.robot, link)[0] for link in range(-1, 8)]
    specified = [link.mass for link in world.geometry.links]
    assert masses == pytest.approx([m * k for m, k in zip(specified, truth.mass_scales)], rel=1e-9)
    spec = world.geometry.modules.friction
    floor = c.getDynamicsInfo(0, -1)[1]  # the arena's plane
    for link in range(-1, 8):  # Bullet multiplies the two: the robot's true coefficient
        assert c.getDynamicsInfo(world.robot, link)[1] * floor == pytest.approx(spec * truth.friction_scale)
    lab.start()
    try:
        time.sleep(0.3)
        with lab._lock:
            torques = world.joint_states()[2]
        assert np.max(np.abs(torques)) < 1e-6  # limp until its robotd sends pulses, servo model or not
    finally:
        lab.stop()


def test_the_arena_turns_pulses_into_the_angles_of_the_true_servos_and_relaxes_them():
    """Hinge 1's servo is mounted the other way round and its neutral is 30 us off: 1700 us turns it to
    -(1700 - 1530) x 0.096 = -16.3 deg, where the configuration alone would say +19.2 deg."""
    from robotctl.core.pulses import ServoMapping
    from robotctl.host.lab.world import LabWorld, RobotSpec
    from robotctl.sim.as_built import RobotTruth, ServoTruth

    truth = [ServoTruth()] * 8
    truth[1] = ServoTruth(neutral_error_us=30.0, direction=-1)
    mapping = ServoMapping(1500.0, 800.0, 2200.0, 0.096)
    lab = LabWorld([RobotSpec("spider9", SPIDER9, (mapping,) * 8, RobotTruth(tuple(truth)))])
    port = lab.start()["spider9"]
    try:
        assert lab.relaxed("spider9")
        bank = parse_backend(lab_table(port), SPIDER9, WHERE).open()
        pulses = [1500.0] * 8
        pulses[1] = 1700.0
        pulses[2] = 1600.0  # a true servo: +9.6 deg
        bank.write(pulses)
        expected = np.zeros(8)
        expected[1], expected[2] = -16.32, 9.6

        def there():
            return np.max(np.abs(np.degrees(lab.hinge_angles("spider9")) - expected)) < 1.5

        wait_until(there, timeout=30, what=f"hinges at {expected} deg, got {np.degrees(lab.hinge_angles('spider9'))}")
        assert not lab.relaxed("spider9") and lab.status()["robots"]["spider9"]["connected"]
        bank.relax()
        wait_until(lambda: lab.robots["spider9"].command is None and lab.relaxed("spider9"), timeout=30, what="relaxed")
        time.sleep(0.2)
        with lab._lock:
            torques = lab.robots["spider9"].world.joint_states()[2]
        assert np.max(np.abs(torques)) < 1e-6  # limp: the motors give no torque
        bank.close()
        assert lab.timing()["steps"] > 0
    finally:
        lab.stop()


def test_the_arena_gives_the_camera_each_module_box_and_the_marker_on_the_core_top():
    """The boxes are the simulator's geometry boxes (spider9: 33) posed by the link states: at rest the core
    box stands on the floor, and the marker lies at the centre of its top face, turned with the core."""
    from robotctl.core.geometry import build_geometry
    from robotctl.core.modules import load_module_set
    from robotctl.core.pulses import ServoMapping
    from robotctl.host.lab.world import LabWorld, RobotSpec
    from robotctl.sim.as_built import RobotTruth, ServoTruth

    lab = LabWorld(
        [
            RobotSpec(
                "spider9", SPIDER9, (ServoMapping(1500.0, 800.0, 2200.0, 0.096),) * 8, RobotTruth((ServoTruth(),) * 8)
            )
        ]
    )
    try:
        for _ in range(200):  # 1 s of physics: the body settles on the floor
            pybullet_step(lab)
        boxes, markers = lab.scene({"spider9": 3})
        modules = load_module_set()
        assert len(boxes) == len(build_geometry(SPIDER9, modules).boxes)
        core = boxes[0]
        np.testing.assert_allclose(core.size, modules.core.size)
        assert abs(core.centre[2] - modules.core.size[2] / 2) < 0.002
        assert min(float(b.corners()[:, 2].min()) for b in boxes) > -0.002  # nothing through the floor
        (marker,) = markers
        x, y, _, heading = lab.core_pose("spider9")
        assert marker.marker_id == 3 and abs(marker.height - modules.core.size[2]) < 0.002
        assert math.hypot(marker.x - x, marker.y - y) < 0.002 and marker.heading == pytest.approx(heading)
    finally:
        lab.stop()


def pybullet_step(lab) -> None:
    with lab._lock:
        lab.arena.step()


# --- robotctl lab, end to end -----------------------------------------------------------------------------


def lab_files_are_what_a_trial_needs(folder: Path, url: str) -> None:
    """arena.toml names camera.toml (the lens's true intrinsics) and the robot marker on the core's top;
    robots.toml gives the robot its marker id; the camera stream opens like a network camera."""
    from robotctl.calibration.arena import load_arena
    from robotctl.calibration.capture import open_source
    from robotctl.host.lab.session import LENS
    from robotctl.host.robots.registry import load_registry

    arena = load_arena(folder / "arena.toml")
    np.testing.assert_allclose(arena.intrinsics.matrix, LENS.matrix)
    np.testing.assert_allclose(arena.intrinsics.distortion, LENS.distortion, atol=1e-8)
    assert len(arena.floor) >= 4 and arena.robot.height_m == pytest.approx(0.0603, abs=0.001)
    assert load_registry(folder / "robots.toml").robot("spider9").marker_id == 0
    with open_source(camera=url) as source:
        assert source.size == (1280, 960)


def test_robotctl_lab_runs_a_real_robotd_that_walks_the_simulated_spider9(tmp_path, monkeypatch):
    from robotctl.host.lab.status import STATUS_S
    from robotctl.host.robots.link import connect
    from robotctl.host.robots.registry import load_registry

    folder = tmp_path / "lab"
    lab = start_lab(folder)
    try:
        state = json.loads((folder / "lab.json").read_text())
        robotd = state["robots"]["spider9"]["robotd_pid"]
        assert alive(robotd)
        lab_files_are_what_a_trial_needs(folder, state["camera"])
        monkeypatch.chdir(folder)  # robots.toml, found in the working directory
        runner = CliRunner()
        result = runner.invoke(cli, ["status", "spider9"])
        assert result.exit_code == 0 and "body spider9" in result.output, result.output
        result = runner.invoke(cli, ["upload", "spider9", str(ROOT / "examples" / "spider9-forward.json")])
        assert result.exit_code == 0 and "d0" in result.output, result.output

        def core() -> np.ndarray:
            pose = json.loads((folder / "status.json").read_text())["robots"]["spider9"]["core"]
            return np.array([pose["x"], pose["y"]])

        def relaxed_since(moment: float) -> bool:
            """A status.json written after `moment` (the lab rewrites it every STATUS_S) with the servos relaxed."""
            path = folder / "status.json"
            return path.stat().st_mtime > moment and json.loads(path.read_text())["robots"]["spider9"]["relaxed"]

        start = core()
        link = connect(load_registry(folder / "robots.toml").robot("spider9"))
        link.send(Start(name="d0", duration=4))
        wait_until(lambda: not link.send(GetStatus()).running, timeout=60, what="the trial's end")
        assert link.send(GetStatus()).stopped_by == "end"
        link.close()
        ended = time.time()
        wait_until(
            lambda: relaxed_since(ended), timeout=10 + 2 * STATUS_S, what="a status.json written after the trial"
        )
        moved = float(np.linalg.norm(core() - start))
        assert moved > 0.05, f"the spider9 core moved {moved:.3f} m"
        assert json.loads((folder / "status.json").read_text())["robots"]["spider9"]["relaxed"]
        result = runner.invoke(
            cli, ["lab", "reset", "--dir", str(folder)]
        )  # carried back to its start, for the next trial
        assert result.exit_code == 0 and "spider9 carried back to the start" in result.output, result.output
        wait_until(
            lambda: np.linalg.norm(core() - start) < 0.01,
            timeout=10,
            what=f"spider9 back at {start}, it is at {core()}",
        )

        result = runner.invoke(cli, ["lab", "stop", "--dir", str(folder)])
        assert result.exit_code == 0 and f"lab (pid {lab.pid}) stopped" in result.output, result.output
        assert lab.wait(timeout=60) == 0
        assert "lab stopped" in lab.stdout.read()
        assert not alive(robotd) and not (folder / "lab.json").exists()
        final = json.loads((folder / "status.json").read_text())["robots"]["spider9"]
        assert final["robotd"] == "stopped" and final["relaxed"]
        assert "stopping: servos to neutral, then relaxed" in (folder / "spider9" / "robotd.log").read_text()
        assert runner.invoke(cli, ["lab", "stop", "--dir", str(folder)]).exit_code == 1  # no lab runs there now
    finally:
        kill_lab(lab, folder)


def test_lab_json_appears_once_the_lab_is_ready_and_a_second_lab_from_inside_it_names_it_and_leaves_nothing(
    tmp_path, monkeypatch
):
    """A script that waits for lab.json finds the registry written and robotd answering; `robotctl lab --dir lab`
    from inside the lab's folder (a second lab in lab/lab, on the camera port the first holds) fails naming the
    first lab and leaves no lab/lab; from inside, `lab reset` and `lab stop` without --dir act on the lab there,
    and `--dir lab` names the lab that does run."""
    folder = tmp_path / "lab"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    lab = subprocess.Popen(
        [sys.executable, "-m", "robotctl.host", "lab", "--dir", str(folder), "--gap", "none", "--camera-port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    try:
        state = json.loads(
            wait_until(
                lambda: (folder / "lab.json").exists() and (folder / "lab.json").read_text(),
                timeout=120,
                what="lab.json",
            )
        )
        assert (folder / "robots.toml").exists()
        monkeypatch.chdir(folder)
        runner = CliRunner()
        result = runner.invoke(cli, ["status", "spider9"])
        assert result.exit_code == 0 and "body spider9" in result.output, result.output  # robotd is up
        assert state["arena"]["pid"] not in (None, lab.pid) and alive(
            state["arena"]["pid"]
        )  # physics in its own process

        camera_port = state["ports"]["camera"]
        result = runner.invoke(cli, ["lab", "--dir", "lab", "--camera-port", str(camera_port)])
        assert result.exit_code == 1
        assert f"port {camera_port}: the lab in {folder} (pid {lab.pid}) holds it" in result.output, result.output
        assert not (folder / "lab").exists()

        result = runner.invoke(cli, ["lab", "reset"])
        assert result.exit_code == 0 and f"lab (pid {lab.pid}): spider9 carried back" in result.output, result.output
        result = runner.invoke(cli, ["lab", "stop", "--dir", "lab"])
        assert result.exit_code == 1 and f"labs running: {folder} (pid {lab.pid})" in result.output, result.output
        result = runner.invoke(cli, ["lab", "stop"])
        assert result.exit_code == 0 and f"lab (pid {lab.pid}) stopped" in result.output, result.output
        assert lab.wait(timeout=60) == 0
        assert not (folder / "lab.json").exists() and not alive(state["arena"]["pid"])
    finally:
        kill_lab(lab, folder)


def test_a_lab_that_cannot_start_leaves_its_folder_as_it_was(tmp_path):
    """A camera port some other program holds: refused before anything is built or written, naming the port."""
    folder = tmp_path / "lab"
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = CliRunner().invoke(cli, ["lab", "--dir", str(folder), "--camera-port", str(port)])
    assert result.exit_code == 1
    assert f"the camera stream cannot listen on port {port}: Address already in use; give another port" in result.output
    assert not folder.exists()


TRIAL_S = 8.0


def test_a_virtual_trial_is_tracked_and_scored_as_the_simulator_scores_it(tmp_path, monkeypatch, capsys):
    """Upload, `robotctl trial` through the lab's camera, score: the whole real pipeline on a simulated spider9,
    against the simulator's own evaluation of the same controller (both take the start pose after the ramp in
    and its rest). Compared: each of the 11 sample points relative to the start, the start heading, the
    displacement and the fitness: toward 0 deg, as the trial scored it (the gait's first 8 s go mostly toward
    -40 deg, so this fitness is near 0: within 0.01), and the tracked trajectory toward -40 deg (within 15 %).
    Tolerances: 8 cm per sample point, 10 % of the displacement, 1 deg of start heading (the physics steps land on
    the wall clock and the pulses on PCA9685 counts, so the lurching gait - the core at up to 0.4 m/s over 0.1 s -
    drifts a few cm from the simulator's; the trial's t = 0 is known to a frame period).
    """
    from robotctl.core.controller import load_controller
    from robotctl.core.fitness import score
    from robotctl.core.trajectory import read_trajectory_csv
    from robotctl.sim.simulator import evaluate

    folder = tmp_path / "lab"
    lab = start_lab(folder)
    try:
        state = json.loads((folder / "lab.json").read_text())
        robotd = state["robots"]["spider9"]["robotd_pid"]
        monkeypatch.chdir(folder)
        runner = CliRunner()
        controller = ROOT / "examples" / "spider9-forward.json"
        assert runner.invoke(cli, ["upload", "spider9", str(controller)]).exit_code == 0
        started = time.monotonic()
        result = runner.invoke(
            cli, ["trial", "spider9", "--direction", "0", "--duration", str(TRIAL_S), "--rest", "1", "--json"]
        )  # the lab's camera: the default in its folder
        took = time.monotonic() - started
        assert result.exit_code == 0, result.output
        (trial,) = json.loads(result.stdout)
        summary = json.loads((Path(trial["folder"]) / "summary.json").read_text())
        camera = json.loads((folder / "status.json").read_text())["camera"]
        frames = summary["frames"]
        rate = (frames["ok"] + frames["missing"] + frames["rejected"]) / (
            took - 2.0
        )  # less the link's and the stream's opening

        sim = evaluate(SPIDER9, load_controller(controller), duration=TRIAL_S)
        simulated = sim.score
        sideways = (
            score(read_trajectory_csv(Path(trial["folder"]) / "trajectory.csv"), -40.0).fitness,
            score(sim.trajectory, -40.0).fitness,
        )
        tracked_at, simulated_at = np.array(summary["score"]["samples"])[:, 1:], np.array(simulated.samples)[:, 1:]
        apart = np.linalg.norm((tracked_at - tracked_at[0]) - (simulated_at - simulated_at[0]), axis=1)
        heading_apart = summary["start_pose"]["heading_deg"] - simulated.heading_deg
        with capsys.disabled():
            print(
                f"\nvirtual trial of {TRIAL_S:g} s: fitness {summary['fitness']:.4f} tracked, "
                f"{simulated.fitness:.4f} simulated "
                f"(toward -40 deg: {sideways[0]:.4f} tracked, {sideways[1]:.4f} simulated); "
                f"start heading {heading_apart:+.2f} deg apart; displacement "
                f"{summary['score']['displacement_m']:.3f} m tracked, {simulated.displacement_m:.3f} m simulated; "
                "sample points "
                f"{100 * apart.min():.1f}-{100 * apart.max():.1f} cm apart; camera {camera['fps']} fps served, about "
                f"{rate:.0f} fps tracked; frames {frames}; trial command {took:.1f} s"
            )
        assert summary["score"]["displacement_m"] > 0.05
        assert frames["missing"] + frames["rejected"] <= 0.05 * frames["ok"]
        assert apart.max() < 0.08
        assert abs(heading_apart) < 1.0
        assert summary["score"]["displacement_m"] == pytest.approx(simulated.displacement_m, rel=0.10)
        assert abs(summary["fitness"] - simulated.fitness) < 0.01
        assert sideways[0] == pytest.approx(
            sideways[1], rel=0.15
        )  # measured +4 to +10 % before the marker height was measured, +2 % after (docs/lab.md)

        assert runner.invoke(cli, ["lab", "stop", "--dir", str(folder)]).exit_code == 0
        assert lab.wait(timeout=60) == 0
        assert not alive(robotd) and not (folder / "lab.json").exists()
        with pytest.raises(OSError):  # the camera stream is closed with the lab
            socket.create_connection(("127.0.0.1", int(state["camera"].split(":")[2].split("/")[0])), timeout=2).close()
    finally:
        kill_lab(lab, folder)


# --- calibration in the lab --------------------------------------------------------------------------------


def test_the_servo_wizard_recovers_the_hidden_neutral_errors_and_flips(tmp_path, capsys):
    """The wizard, against hinges that move, played by a person who looks at the lab's hinge angles: the
    stored offsets are the hidden neutral errors within one PCA9685 count (20000 / 4096 us at 50 Hz) and the
    directions the true ones. The gap has the servos' neutral errors and flips but no servo model: a
    deadband or backlash would hide a straight limb's last microseconds from anyone (docs/lab.md)."""
    from robotctl.calibration.servo_wizard import ServoWizard
    from robotctl.host.lab.files import MAPPING
    from robotctl.host.lab.person import LabPerson
    from robotctl.host.robots.link import connect
    from robotctl.host.robots.registry import load_registry

    gap = tmp_path / "gap.toml"
    gap.write_text(
        "torque_speed_line = false\ndeadband_us = 0\nbacklash_deg = 0\nlatency_s = 0\n"
        "friction_spread = 0\nmass_spread = 0\n"
    )
    folder = tmp_path / "lab"
    lab = start_lab(folder, str(gap), "--stand")  # no limb bears weight: straight is where the servo puts it
    try:
        entry = load_registry(folder / "robots.toml").robot("spider9")
        person = LabPerson(folder, "spider9", MAPPING.degrees_per_us)
        started = time.monotonic()
        with connect(entry) as link:
            document = ServoWizard(link, "spider9", entry.body, person, tmp_path / "calibration.json").run()
        took = time.monotonic() - started
        truth = json.loads((folder / ".truth.json").read_text())["robots"]["spider9"]["servos"]
        stored = document["servos"]
        errors = {h: stored[h]["offset_us"] - truth[h]["neutral_error_us"] for h in truth}
        with capsys.disabled():
            print(
                f"\nservo wizard in the lab ({took:.0f} s): recovered - true neutral error, us: "
                + ", ".join(f"{h} {e:+.1f}" for h, e in errors.items())
            )
        assert all(abs(e) <= 20000 / 4096 for e in errors.values()), errors
        assert {h: stored[h]["direction"] for h in truth} == {h: truth[h]["direction"] for h in truth}
        assert any(t["direction"] == -1 for t in truth.values())  # a flip was there to be found
    finally:
        kill_lab(lab, folder)


def test_the_servo_wizard_calibrates_a_long_body_of_worse_servos(tmp_path, capsys):
    """gecko12 on the worse-servos gap (examples/gaps/worse-servos.toml: 6-us deadband, 1.6 deg of backlash,
    60-us neutral errors): the person's first nudges can be taken up by the play, so they nudge on until the
    hinge has clearly moved, and probe again if a move turns it the other way than meant; on the stand no limb
    bears weight (its spine hinges could not hold the rest out straight). Every hinge is calibrated, every flip
    found, each offset within what a deadband and play leave to an eye (docs/lab.md)."""
    from robotctl.calibration.servo_wizard import ServoWizard
    from robotctl.host.lab.files import MAPPING
    from robotctl.host.lab.person import LabPerson
    from robotctl.host.robots.link import connect
    from robotctl.host.robots.registry import load_registry

    folder = tmp_path / "lab"
    lab = start_lab(folder, str(ROOT / "examples" / "gaps" / "worse-servos.toml"), "--stand", "gecko12")
    try:
        entry = load_registry(folder / "robots.toml").robot("gecko12")
        with connect(entry) as link:
            document = ServoWizard(
                link,
                "gecko12",
                entry.body,
                LabPerson(folder, "gecko12", MAPPING.degrees_per_us),
                tmp_path / "calibration.json",
            ).run()
        truth = json.loads((folder / ".truth.json").read_text())["robots"]["gecko12"]["servos"]
        stored = document["servos"]
        errors = {h: stored[h]["offset_us"] - truth[h]["neutral_error_us"] for h in truth}
        with capsys.disabled():
            print(
                "\nworse servos, gecko12: recovered - true neutral error, us: "
                + ", ".join(f"{h} {e:+.1f}" for h, e in errors.items())
            )
        assert {h: stored[h]["direction"] for h in truth} == {h: truth[h]["direction"] for h in truth}
        assert any(t["direction"] == -1 for t in truth.values())
        assert all(abs(e) <= 20.0 for e in errors.values()), (
            errors
        )  # 2 deg: the eye's 0.5 deg, the deadband and the play
    finally:
        if lab.poll() is None:
            lab.kill()
            lab.wait()
        if (folder / "lab.json").exists():
            for robot in json.loads((folder / "lab.json").read_text())["robots"].values():
                if alive(robot["robotd_pid"]):
                    os.kill(robot["robotd_pid"], 9)


def test_the_camera_and_the_arena_are_calibrated_from_the_lab_streams(tmp_path, capsys):
    """`robotctl calibrate camera` on the board's stream recovers the virtual lens (focal length within 1 %,
    k1 within 0.01), and `robotctl calibrate arena` on the camera's stream, with that calibration, the
    camera's true place (within 0.5 % of its height) with every floor marker's residual within 15 mm."""
    from robotctl.calibration.arena import load_arena
    from robotctl.host.lab.camera import overhead_pose
    from robotctl.host.lab.files import FLOOR_MARKER_M
    from robotctl.host.lab.session import LENS

    folder = tmp_path / "lab"
    lab = start_lab(folder)
    try:
        state = json.loads((folder / "lab.json").read_text())

        def robotctl(*args: str) -> dict:
            done = subprocess.run(
                [sys.executable, "-m", "robotctl.host", *args, "--json"],
                cwd=folder,
                capture_output=True,
                text=True,
                stdin=subprocess.DEVNULL,
                timeout=120,
            )
            assert done.returncode == 0, done.stderr
            return json.loads(done.stdout)

        camera = robotctl(
            "calibrate",
            "camera",
            "--camera",
            state["board"],
            "--interval",
            "1",
            "--max-views",
            "15",
            "-o",
            "camera.toml",
        )
        matrix, k1 = np.array(camera["matrix"]), camera["distortion"][0]
        arena = robotctl("calibrate", "arena", "--camera", state["camera"])
        half = FLOOR_MARKER_M / 2  # the lab places its camera to see every floor marker's corners
        true_pose = overhead_pose(
            np.array(
                [
                    [m.x + dx, m.y + dy, 0.0]
                    for m in load_arena(folder / "arena.toml").floor
                    for dx in (-half, half)
                    for dy in (-half, half)
                ]
            ),
            LENS,
        )
        placed = np.linalg.norm(np.array(arena["camera_centre_m"]) - true_pose.centre)
        with capsys.disabled():
            print(
                f"\nlab calibration: focal {matrix[0, 0]:.1f} px (true {LENS.matrix[0, 0]:.1f}), k1 {k1:+.4f} "
                f"(true {LENS.distortion[0]:+.4f}), RMS {camera['rms_px']:.3f} px over {camera['views_used']} views; "
                f"camera placed {1000 * placed:.1f} mm from its "
                f"true place, worst floor residual {max(arena['residuals_mm'].values()):.2f} mm"
            )
        assert matrix[0, 0] == pytest.approx(LENS.matrix[0, 0], rel=0.01) and abs(k1 - LENS.distortion[0]) < 0.01
        # The camera sees an 8 x 9 m arena from 11.3 m up: 12 mm and 12.5 mm measured (at 3.2 m over the earlier
        # 3.4 x 2.6 m arena: 2.5 mm and 1.2 mm); a focal length 0.2 % off moves a camera that far by centimetres.
        assert placed < 0.005 * true_pose.centre[2] and max(arena["residuals_mm"].values()) < 15.0
    finally:
        kill_lab(lab, folder)


@pytest.mark.parametrize("late, dropped, refused", [(0, 0.0, False), (40, 0.0, False), (41, 0.0, True), (0, 0.3, True)])
def test_a_trial_during_which_the_lab_s_physics_or_robotd_fell_behind_is_refused(tmp_path, late, dropped, refused):
    """Over the trial (4000 physics steps, 20 s), more than 1 % of them late or any lag given up refuses it; so do
    more than 1 % of robotd's control ticks missed."""
    from robotctl.core.errors import TrialError
    from robotctl.host.lab.fidelity import LabTiming

    def physics(steps, late_steps, dropped_s):
        (tmp_path / "status.json").write_text(
            json.dumps({"physics": {"steps": steps, "late_steps": late_steps, "dropped_s": dropped_s}})
        )

    physics(1000, 5, 0.5)
    watch = LabTiming({"folder": str(tmp_path)})
    physics(5000, 5 + late, 0.5 + dropped)
    if refused:
        with pytest.raises(
            TrialError,
            match=rf"physics did not keep the wall clock during it \({late} of 4000 steps .* "
            rf"{dropped:.2f} s given up\)",
        ):
            watch.check(TrialLog(rate_hz=50.0, ticks=1000, overruns=0))
    else:
        watch.check(TrialLog(rate_hz=50.0, ticks=1000, overruns=10))
    with pytest.raises(TrialError, match=r"robotd missed 11 of its 1000 control ticks"):
        watch.check(TrialLog(rate_hz=50.0, ticks=1000, overruns=11))
