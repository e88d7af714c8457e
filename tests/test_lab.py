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
from robotctl.core.body import load_body
from robotctl.core.errors import ConfigError
from robotctl.core.protocol import REPLY, REQUEST, Decoder, Frame, encode
from robotctl.firmware.servos import parse_backend
from robotctl.host.cli import cli

ROOT = Path(__file__).resolve().parent.parent
SPIDER9 = load_body("spider9")
WHERE = "robotd.toml.driver"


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


def wait_for(condition, timeout: float = 30.0, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


# --- the lab servo backend -------------------------------------------------------------------------------


def test_the_lab_backend_sends_hello_pulses_and_relax_frames():
    arena = FakeArena()
    bank = parse_backend(lab_table(arena.port), SPIDER9, WHERE).open()
    pulses = [1500.0 + 10 * i for i in range(8)]
    bank.write(pulses)
    bank.relax()
    bank.close()  # relaxes once more
    wait_for(lambda: len(arena.messages) == 4, what="4 frames")
    assert arena.messages == [{"cmd": "hello", "robot": "spider9", "hinges": 8}, {"cmd": "pulses", "pulses": pulses},
                              {"cmd": "relax"}, {"cmd": "relax"}]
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
    wait_for(lambda: arena.messages, what="hello")
    arena.close()
    with pytest.raises(OSError, match="the lab arena at 127.0.0.1:.* is gone"):
        for _ in range(100):  # the first sends may still reach the closed socket's buffer
            bank.write([1500.0] * 8)
            time.sleep(0.01)
    bank.close()  # nothing left to relax: no error


@pytest.mark.parametrize("change, message", [
    ({"frequency": 50.0}, r"robotd\.toml\.driver: unknown key.*frequency"),
    ({"address": "127.0.0.1"}, r"robotd\.toml\.driver\.address: '127\.0\.0\.1' is not HOST:PORT"),
    ({"address": "127.0.0.1:70000"}, r"robotd\.toml\.driver\.address: '127\.0\.0\.1:70000' is not HOST:PORT"),
    ({"robot": " "}, r"robotd\.toml\.driver\.robot: give the robot's name"),
    ({"channels": [0, 1, 2]}, r"robotd\.toml\.driver\.channels: 3 given, but body spider9 has 8 hinges"),
    ({"channels": [0, 1, 2, 3, 4, 5, 6, 16]}, r"robotd\.toml\.driver\.channels: .*channels 0\.\.15"),
])
def test_the_lab_backend_checks_its_keys(change, message):
    with pytest.raises(ConfigError, match=message):
        parse_backend({**lab_table(1234), **change}, SPIDER9, WHERE)


def test_the_lab_backend_names_the_key_when_the_arena_is_missing_or_refuses():
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ConfigError, match=r"driver\.address: cannot reach the lab arena at 127\.0\.0\.1:\d+"):
        parse_backend(lab_table(port), SPIDER9, WHERE).open()
    arena = FakeArena(refuse="this socket is robot 'gecko7''s")
    with pytest.raises(ConfigError, match=r"driver\.robot: the lab arena .* refused robot 'spider9': this socket is robot"):
        parse_backend(lab_table(arena.port), SPIDER9, WHERE).open()
    arena.close()


# --- the arena ---------------------------------------------------------------------------------------------


def test_the_hidden_truth_is_seeded_and_none_without_a_gap():
    from robotctl.host.lab.world import ServoTruth, hidden_truth

    assert hidden_truth(8, "none", np.random.default_rng(1)) == (ServoTruth(),) * 8
    truth = hidden_truth(8, "default", np.random.default_rng(1))
    assert truth == hidden_truth(8, "default", np.random.default_rng(1)) != hidden_truth(8, "default", np.random.default_rng(2))
    assert all(abs(t.neutral_error_us) <= 40 for t in truth) and len({t.neutral_error_us for t in truth}) == 8
    assert [t.direction for t in truth].count(-1) == 2


def test_the_arena_turns_pulses_into_the_angles_of_the_true_servos_and_relaxes_them():
    """Hinge 1's servo is mounted the other way round and its neutral is 30 us off: 1700 us turns it to
    -(1700 - 1530) x 0.096 = -16.3 deg, where the configuration alone would say +19.2 deg."""
    from robotctl.core.pulses import ServoMapping
    from robotctl.host.lab.world import LabWorld, RobotSpec, ServoTruth

    truth = [ServoTruth()] * 8
    truth[1] = ServoTruth(neutral_error_us=30.0, direction=-1)
    mapping = ServoMapping(1500.0, 800.0, 2200.0, 0.096)
    lab = LabWorld([RobotSpec("spider9", SPIDER9, (mapping,) * 8, tuple(truth))])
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

        wait_for(there, timeout=30, what=f"hinges at {expected} deg, got {np.degrees(lab.hinge_angles('spider9'))}")
        assert not lab.relaxed("spider9") and lab.status()["robots"]["spider9"]["connected"]
        bank.relax()
        wait_for(lambda: lab.robots["spider9"].command is None and lab.relaxed("spider9"), what="relaxed")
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
    from robotctl.core.modules import load_module_set
    from robotctl.core.pulses import ServoMapping
    from robotctl.host.lab.world import LabWorld, RobotSpec, ServoTruth
    from robotctl.sim.geometry import build_geometry

    lab = LabWorld([RobotSpec("spider9", SPIDER9, (ServoMapping(1500.0, 800.0, 2200.0, 0.096),) * 8, (ServoTruth(),) * 8)])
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
    from robotctl.sim.simulator import pybullet

    with lab._lock:
        pybullet.stepSimulation(physicsClientId=lab.cid)


# --- robotctl lab, end to end -----------------------------------------------------------------------------


def _alive(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return status != "Z"


def start_lab(folder: Path) -> subprocess.Popen:
    """`robotctl lab --gap none` in `folder` (camera on any free port), once it says it is ready."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    lab = subprocess.Popen([sys.executable, "-m", "robotctl.host", "lab", "--dir", str(folder), "--gap", "none", "--camera-port", "0"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    first = lab.stdout.readline()
    while first and not first.startswith("lab ready"):
        first = lab.stdout.readline()
    assert first.startswith("lab ready"), f"the lab did not start: {lab.stdout.read()}"
    return lab


def lab_files_are_what_a_trial_needs(folder: Path, url: str) -> None:
    """arena.toml names camera.toml (the lens's true intrinsics) and the robot marker on the core's top;
    robots.toml gives the robot its marker id; the camera stream opens like a network camera."""
    from robotctl.host.arena import load_arena
    from robotctl.host.capture import open_source
    from robotctl.host.lab.session import LENS
    from robotctl.host.registry import load_registry

    arena = load_arena(folder / "arena.toml")
    np.testing.assert_allclose(arena.intrinsics.matrix, LENS.matrix)
    np.testing.assert_allclose(arena.intrinsics.distortion, LENS.distortion, atol=1e-8)
    assert len(arena.floor) >= 4 and arena.robot.height_m == pytest.approx(0.0603, abs=0.001)
    assert load_registry(folder / "robots.toml").robot("spider9").marker_id == 0
    with open_source(camera=url) as source:
        assert source.size == (1280, 960)


def test_robotctl_lab_runs_a_real_robotd_that_walks_the_simulated_spider9(tmp_path, monkeypatch):
    from robotctl.host.link import connect
    from robotctl.host.registry import load_registry

    folder = tmp_path / "lab"
    lab = start_lab(folder)
    try:
        state = json.loads((folder / "lab.json").read_text())
        robotd = state["robots"]["spider9"]["robotd_pid"]
        assert _alive(robotd)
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

        start = core()
        link = connect(load_registry(folder / "robots.toml").robot("spider9"))
        link.call("start", retry=False, name="d0", duration=4)
        wait_for(lambda: not link.call("status")["running"], timeout=60, what="the trial's end")
        assert link.call("status")["stopped_by"] == "end"
        link.close()
        time.sleep(2.5)  # status.json is written every second
        moved = float(np.linalg.norm(core() - start))
        assert moved > 0.05, f"the spider9 core moved {moved:.3f} m"
        assert json.loads((folder / "status.json").read_text())["robots"]["spider9"]["relaxed"]

        result = runner.invoke(cli, ["lab", "stop", "--dir", str(folder)])
        assert result.exit_code == 0 and f"lab (pid {lab.pid}) stopped" in result.output, result.output
        assert lab.wait(timeout=60) == 0
        assert "lab stopped" in lab.stdout.read()
        assert not _alive(robotd) and not (folder / "lab.json").exists()
        final = json.loads((folder / "status.json").read_text())["robots"]["spider9"]
        assert final["robotd"] == "stopped" and final["relaxed"]
        assert "stopping: servos to neutral, then relaxed" in (folder / "spider9" / "robotd.log").read_text()
        assert runner.invoke(cli, ["lab", "stop", "--dir", str(folder)]).exit_code == 1  # no lab runs there now
    finally:
        _kill_lab(lab, folder)


def _kill_lab(lab: subprocess.Popen, folder: Path) -> None:
    """After a failed test: the lab and the robotd it left, killed."""
    if lab.poll() is None:
        lab.kill()
        lab.wait()
    if (folder / "lab.json").exists():
        robotd = json.loads((folder / "lab.json").read_text())["robots"]["spider9"]["robotd_pid"]
        if _alive(robotd):
            os.kill(robotd, 9)


TRIAL_S = 8.0


@pytest.mark.slow
def test_a_virtual_trial_is_tracked_and_scored_as_the_simulator_scores_it(tmp_path, monkeypatch, capsys):
    """Upload, `robotctl trial` through the lab's camera, score: the whole real pipeline on a simulated spider9.

    The shipped gait's first 8 s go mostly sideways (0.4 m toward -y, the core swinging +-30 deg), so its
    8-s fitness toward 0 deg is near zero and a relative tolerance on it means nothing; what is compared:
    - the path: each of the 11 sample points, relative to the start, against the simulator's, and the
      displacement (measured in 4 runs: 0.381-0.390 m tracked, 0.395 m simulated; sample points at most
      3.4-4.5 cm apart, at 15-22 fps served);
    - the fitness, against the simulator's trajectory scored from the heading the trial measures, before the
      start command (measured: -0.0013 to -0.0006 tracked, -0.0012 simulated). The simulator's own fitness
      (0.0151) takes the heading after the ramp in and its rest, 28 deg away here: that difference is the
      trial's convention, not the pipeline's, and is printed, not asserted.
    Tolerances: 8 cm per sample point and 10 % of the displacement (the physics steps land on the wall clock
    and the pulses on whole microseconds, so the lurching gait - the core at up to 0.4 m/s over 0.1 s - drifts a few cm
    from the simulator's; the trial's t = 0 is known to a frame period); 0.01 in fitness.
    """
    from robotctl.core.controller import load_controller
    from robotctl.core.fitness import score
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
        result = runner.invoke(cli, ["trial", "--direction", "0", "--duration", str(TRIAL_S), "--rest", "1",
                                     "--camera", state["camera"], "--json"])
        took = time.monotonic() - started
        assert result.exit_code == 0, result.output
        (trial,) = json.loads(result.stdout)
        summary = json.loads((Path(trial["folder"]) / "summary.json").read_text())
        camera = json.loads((folder / "status.json").read_text())["camera"]
        frames = summary["frames"]
        rate = (frames["ok"] + frames["missing"] + frames["rejected"]) / (took - 2.0)  # less the link's and the stream's opening

        sim = evaluate(SPIDER9, load_controller(controller), duration=TRIAL_S)
        like_trial = score(sim.trajectory, 0.0, heading_rad=0.0)  # spawned facing +x: the lab robot before its start
        tracked, simulated = np.array(summary["score"]["samples"])[:, 1:], np.array(like_trial.samples)[:, 1:]
        apart = np.linalg.norm((tracked - tracked[0]) - (simulated - simulated[0]), axis=1)
        with capsys.disabled():
            print(f"\nvirtual trial of {TRIAL_S:g} s: fitness {summary['fitness']:.4f} tracked, {like_trial.fitness:.4f} simulated "
                  f"from the same start heading ({sim.score.fitness:.4f} from the simulator's, "
                  f"{summary['start_pose']['heading_deg'] - sim.score.heading_deg:.1f} deg away); displacement "
                  f"{summary['score']['displacement_m']:.3f} m tracked, {like_trial.displacement_m:.3f} m simulated; sample points "
                  f"{100 * apart.min():.1f}-{100 * apart.max():.1f} cm apart; camera {camera['fps']} fps served, about "
                  f"{rate:.0f} fps tracked; frames {frames}; trial command {took:.1f} s")
        assert summary["score"]["displacement_m"] > 0.05
        assert frames["missing"] + frames["rejected"] <= 0.05 * frames["ok"]
        assert apart.max() < 0.08
        assert summary["score"]["displacement_m"] == pytest.approx(like_trial.displacement_m, rel=0.10)
        assert abs(summary["fitness"] - like_trial.fitness) < 0.01

        assert runner.invoke(cli, ["lab", "stop", "--dir", str(folder)]).exit_code == 0
        assert lab.wait(timeout=60) == 0
        assert not _alive(robotd) and not (folder / "lab.json").exists()
        with pytest.raises(OSError):  # the camera stream is closed with the lab
            socket.create_connection(("127.0.0.1", int(state["camera"].split(":")[2].split("/")[0])), timeout=2).close()
    finally:
        _kill_lab(lab, folder)
