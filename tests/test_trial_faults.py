"""Faults in the loop of a real trial (`robotctl trial` against the real robotd with the fake servo driver, a
live MJPEG stream of the walk video as the camera): the stream stalls, the link is cut, robotd is killed -
each mid-trial. The trial is refused with the reason, the servos end relaxed (after a ramp to neutral, where
robotd lives to do it) and nothing is written: no trial folder, no hidden leftovers, no database row. And a
live stream's frame rate is measured from its frames, not taken from FFmpeg (25 for any MJPEG stream); the
folder and its row are written both or neither.

Each faulted trial is a 20-s trial with 1 s of rest, the fault 1.5 s after robotd reports it running: about
3-6 s a test (plus robotd's start-up), well under the fast tier's 20 s."""

import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from scene import write_arena
from support import NEUTRAL, Cable, width_at

from robotctl.calibration.capture import STALL_S, open_source
from robotctl.core.contract import GetStatus, Heartbeat, Status
from robotctl.host.cli import cli
from robotctl.host.lab.stream import MjpegServer
from robotctl.host.robots.link import Link
from robotctl.host.trials.trials_db import TrialsDB

GAIT = Path(__file__).resolve().parent.parent / "examples" / "spider9-forward.json"
FAULT_AFTER_S = 1.5  # the fault comes this long after robotd reports the trial running
BUSY_S = 1.6  # a host loop blocked this long misses robotd's 1-s heartbeat window
CHANNELS = [NEUTRAL[h] for h in NEUTRAL]  # neutral pulse per channel, in channel order


class WalkCamera:
    """The walk video served as a live MJPEG stream at its own 10 fps (looped); `stall()` makes the frame
    source block, as a network camera that hangs, until `close()`."""

    def __init__(self, video: Path, fps: float = 10.0) -> None:
        self.capture, self.stalled, self.released = cv2.VideoCapture(str(video)), threading.Event(), threading.Event()
        self.server = MjpegServer(self._frame, fps=fps)
        self.url = self.server.url

    def _frame(self) -> np.ndarray:
        if self.stalled.is_set():
            self.released.wait(120)
        ok, frame = self.capture.read()
        if not ok:
            self.capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = self.capture.read()
        return frame

    def stall(self) -> None:
        self.stalled.set()

    def close(self) -> None:
        self.released.set()
        self.server.close()
        self.capture.release()


@pytest.fixture
def camera(walk_video):
    cam = WalkCamera(walk_video.video)
    yield cam
    cam.close()


class MidTrial:
    """Watches robotd over its serial line (the host's trial uses TCP) and, FAULT_AFTER_S after the trial
    starts running, does `fault` (in a thread, while the CLI runs the trial in the test's)."""

    def __init__(self, robotd, fault) -> None:
        self.link = Link(robotd.serial_url, timeout=10.0, name="watcher")
        self.fault, self.done, self.error = fault, threading.Event(), None
        self.thread = threading.Thread(target=self._watch, daemon=True)
        self.thread.start()

    def _watch(self) -> None:
        try:
            deadline = time.monotonic() + 120
            while not self.link.send(GetStatus()).running:
                assert time.monotonic() < deadline, "the trial never started"
                time.sleep(0.05)
            time.sleep(FAULT_AFTER_S)
            self.link.close()
            self.fault()
        except BaseException as exc:  # reported by the test
            self.error = exc
        finally:
            self.done.set()

    def join(self) -> None:
        assert self.done.wait(60) and self.error is None, self.error


def run(*args):
    started = time.monotonic()
    result = CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)
    text = result.stdout if "--json" in args else result.output  # with --json, stdout is the JSON alone
    return result.exit_code, text, time.monotonic() - started


def trial(registry: Path, camera_url: str, out: Path, tmp_path: Path):
    """A 20-s trial (never reached: the fault comes first), 1 s of rest."""
    return run(
        "trial",
        "--direction",
        0,
        "--duration",
        20,
        "--rest",
        1,
        "--camera",
        camera_url,
        "--arena",
        write_arena(tmp_path),
        "--output",
        out,
        "--registry",
        registry,
    )


def uploaded(robotd, tmp_path: Path) -> Path:
    registry = robotd.registry(tmp_path, marker_id=0)
    code, out, _ = run("upload", "spider9-a", GAIT, "--registry", registry)
    assert code == 0, out
    return registry


def nothing_written(out: Path) -> None:
    assert [p.name for p in out.iterdir()] == ["trials.sqlite"]  # no folder, no hidden video or .partial
    assert TrialsDB(out / "trials.sqlite").trials() == []


def robot_status(robotd, until_stopped_s: float = 30.0) -> Status:
    """robotd's status over the serial line, once its trial is no longer running."""
    with Link(robotd.serial_url, timeout=10.0, name="checker") as link:
        deadline = time.monotonic() + until_stopped_s
        while (status := link.send(GetStatus())).running:
            assert time.monotonic() < deadline, "robotd's trial never stopped"
            time.sleep(0.1)
    return status


def pulses(robotd) -> list:
    """Every pulse robotd's fake chip wrote: [monotonic time, channel, us]; robotd is stopped (SIGTERM) to write
    them."""
    robotd.process.send_signal(signal.SIGTERM)
    assert robotd.process.wait(timeout=30) == 0
    return json.loads(robotd.record.read_text())["0x40"]


def assert_ramped_to_neutral_and_relaxed(history: list, by: float) -> None:
    """Each channel was driven off neutral, then brought back to neutral and relaxed (0 us) before `by`."""
    for channel, neutral in enumerate(CHANNELS):
        widths = [w for t, c, w in history if c == channel and t <= by]
        assert widths[-1] == 0.0, f"channel {channel} not relaxed: {widths[-3:]}"
        driven = [w for w in widths if w]
        assert driven[-1] == pytest.approx(neutral, abs=5.0)  # the last pulse before relaxing: neutral
        assert max(abs(w - neutral) for w in driven) > 20  # the trial did move it
        assert width_at(history, channel, by) == 0.0


def test_a_stalled_camera_refuses_the_trial_and_the_robot_is_stopped(robotd, tmp_path, camera):
    registry = uploaded(robotd, tmp_path)
    out = tmp_path / "trials"
    fault = MidTrial(robotd, camera.stall)
    code, text, took = trial(registry, camera.url, out, tmp_path)
    fault.join()
    assert code != 0
    assert re.search(
        rf"trial refused: camera {re.escape(camera.url)}: no frame for \d+\.\d s \(the camera stream stalled; "
        rf"limit {STALL_S:g} s\)",
        text,
    ), text
    assert "robot spider9-a was stopped: its servos ramp to neutral and relax" in text
    assert "no trial folder or database row was written" in text
    assert took < 60
    status = robot_status(robotd)
    assert status.stopped_by == "stop"  # by the host, not by robotd's heartbeat watchdog: heartbeats went on
    stopped = time.monotonic()
    nothing_written(out)
    assert_ramped_to_neutral_and_relaxed(pulses(robotd), stopped)


def test_ctrl_c_mid_trial_stops_the_robot_and_says_so_and_what_was_kept(robotd, tmp_path, camera, monkeypatch):
    from robotctl.host.tracking.track import TrialTrack

    registry = uploaded(robotd, tmp_path)
    out = tmp_path / "trials"
    pressed, add = threading.Event(), TrialTrack.add

    def ctrl_c(self, stamp, frame):
        if pressed.is_set():
            raise KeyboardInterrupt
        return add(self, stamp, frame)

    monkeypatch.setattr(TrialTrack, "add", ctrl_c)
    fault = MidTrial(robotd, pressed.set)
    code, text, _ = trial(registry, camera.url, out, tmp_path)
    fault.join()
    assert code == 130
    assert text.strip().endswith(
        "trial interrupted; robot spider9-a was stopped: its servos ramp to neutral and relax; "
        "no trial folder or database row was written"
    ), text
    assert "Aborted!" not in text
    assert robot_status(robotd).stopped_by == "stop"
    nothing_written(out)


def test_a_cut_link_refuses_the_trial_and_robotd_relaxes_by_its_watchdog(robotd, tmp_path, camera):
    uploaded(robotd, tmp_path)
    cable = Cable(int(robotd.tcp_url.rsplit(":", 1)[1]))
    registry = robotd.registry(tmp_path, link=cable.url, marker_id=0)
    out = tmp_path / "trials"
    fault = MidTrial(robotd, cable.cut)
    code, text, took = trial(registry, camera.url, out, tmp_path)
    fault.join()
    assert code != 0
    assert "trial refused: robot spider9-a lost the link mid-trial (robot spider9-a: lost the link socket://" in text, (
        text
    )
    assert (
        "it stops the trial by its heartbeat watchdog" in text
        and "if robotd was killed, its servos are limp already" in text
    )
    assert "no trial folder or database row was written" in text
    assert took < 60
    status = robot_status(robotd)
    assert status.stopped_by == "heartbeat"  # robotd stopped by itself
    stopped = time.monotonic()
    nothing_written(out)
    assert_ramped_to_neutral_and_relaxed(pulses(robotd), stopped)


def test_a_killed_robotd_refuses_the_trial(robotd, tmp_path, camera):
    registry = uploaded(robotd, tmp_path)
    out = tmp_path / "trials"
    fault = MidTrial(robotd, lambda: robotd.process.send_signal(signal.SIGKILL))
    code, text, took = trial(registry, camera.url, out, tmp_path)
    fault.join()
    assert code != 0
    assert "trial refused: robot spider9-a lost the link mid-trial" in text, text
    assert "if robotd was killed, its servos are limp already (no process drives them)" in text
    assert "no trial folder or database row was written" in text
    assert took < 60
    assert robotd.process.wait(timeout=10) == -signal.SIGKILL
    nothing_written(out)


def test_a_frame_loop_that_blocks_mid_trial_does_not_starve_the_heartbeats(robotd, tmp_path, camera, monkeypatch):
    """The host's frame loop blocks mid-trial for longer than robotd's heartbeat window (a slow tracking step, as
    on a host busy with other work): the heartbeats come from a thread of their own, so the trial runs to its end
    and is scored, and its summary gives their longest gap, well inside the window."""
    from robotctl.host.tracking.track import TrialTrack

    registry = uploaded(robotd, tmp_path)
    out = tmp_path / "trials"
    busy, add = threading.Event(), TrialTrack.add

    def slow_once(self, stamp, frame):
        if busy.is_set():
            busy.clear()
            time.sleep(BUSY_S)
        return add(self, stamp, frame)

    monkeypatch.setattr(TrialTrack, "add", slow_once)
    fault = MidTrial(robotd, busy.set)
    code, text, _ = run(
        "trial",
        "--direction",
        0,
        "--duration",
        5,
        "--rest",
        1,
        "--camera",
        camera.url,
        "--arena",
        write_arena(tmp_path),
        "--output",
        out,
        "--registry",
        registry,
        "--json",
    )
    fault.join()
    assert code == 0, text
    (summary,) = json.loads(text)
    assert summary["stopped_by"] == "end"
    assert summary["heartbeat"]["period_s"] == 0.25 and summary["heartbeat"]["longest_gap_s"] < 0.5


def test_a_host_too_busy_to_send_heartbeats_is_named_as_the_cause(robotd, tmp_path, camera, monkeypatch):
    """The heartbeat thread itself is held up mid-trial for longer than robotd's heartbeat window (a host so busy
    that even a sleeping thread is not scheduled): robotd stops its trial by its watchdog, and the refusal says that
    this host's heartbeats were that far apart, so the busy side is known. robotd logs when the last one came."""
    registry = uploaded(robotd, tmp_path)
    out = tmp_path / "trials"
    busy, send = threading.Event(), Link.send

    def held_up_once(self, request):
        if isinstance(request, Heartbeat) and busy.is_set():
            busy.clear()
            time.sleep(BUSY_S)
        return send(self, request)

    monkeypatch.setattr(Link, "send", held_up_once)
    fault = MidTrial(robotd, busy.set)
    code, text, _ = run(
        "trial",
        "--direction",
        0,
        "--duration",
        5,
        "--rest",
        1,
        "--camera",
        camera.url,
        "--arena",
        write_arena(tmp_path),
        "--output",
        out,
        "--registry",
        registry,
    )
    fault.join()
    assert code != 0
    gap = re.search(
        r"robot spider9-a stopped the trial early \(stopped by: heartbeat\); its watchdog heard no heartbeat for "
        r"link\.heartbeat_s \(robotd\.toml; 1 s by default\), and this host's were at most (\d+\.\d\d) s apart "
        r"\(one is sent every 0\.25 s\): longer than the window, this host was too busy to send them",
        text,
    )
    assert gap, text
    assert BUSY_S <= float(gap[1]) < BUSY_S + 1.0
    last = re.search(
        r"trial stopped: no heartbeat for link\.heartbeat_s \(1 s\); "
        r"the last came (\d+\.\d\d) s after the start command",
        robotd.log.read_text(),
    )
    assert last and 0.5 < float(last[1]) < 5, robotd.log.read_text()  # mid-trial: about when the fault came
    assert robot_status(robotd).stopped_by == "heartbeat"
    nothing_written(out)


def test_a_live_mjpeg_stream_s_frame_rate_is_measured_not_ffmpeg_s_25():
    with MjpegServer(lambda: np.full((120, 160, 3), 128, np.uint8), fps=15.0) as server:
        with open_source(camera=server.url) as source:
            assert source.fps == 25.0 and not source.fps_measured  # what FFmpeg reports for any MJPEG stream
            stamps = [stamp for _, (stamp, _) in zip(range(12), source.frames())]
            assert source.fps_measured and source.fps == pytest.approx(15.0, abs=1.0)
    assert np.all(np.diff(stamps) >= 0)


def test_a_stall_before_any_trial_names_the_camera_and_the_silence():
    """The stall itself, without a robot: a stream that stops sending raises within STALL_S (+ margin)."""
    stalled, released = threading.Event(), threading.Event()

    def frame():
        if stalled.is_set():
            released.wait(60)
        return np.full((120, 160, 3), 128, np.uint8)

    server = MjpegServer(frame, fps=20.0)
    try:
        with open_source(camera=server.url) as source:
            frames = source.frames()
            for _ in range(12):
                next(frames)
            stalled.set()
            began = time.monotonic()
            with pytest.raises(
                Exception, match=rf"camera {server.url}: no frame for \d\.\d s \(the camera stream stalled"
            ):
                for _ in range(100):
                    next(frames)
            assert STALL_S <= time.monotonic() - began < STALL_S + 5
    finally:
        released.set()
        server.close()


@pytest.fixture(scope="module")
def scored(tmp_path_factory):
    """A scored trial (tests/scene.py's synthetic fixes, no video) to write."""
    from scene import WALKED_S, arena, walked

    from robotctl.host.trials.trial_record import TrialResult

    track = walked(arena(tmp_path_factory.mktemp("faults")), 10.0, 0.0, range(0))
    return TrialResult.from_track(track, 0.0, WALKED_S), track


def test_the_folder_and_its_row_are_written_both_or_neither(tmp_path, scored):
    import contextlib

    from robotctl.host.trials.trial_record import write_trial

    result, track = scored
    db = TrialsDB(tmp_path / "trials.sqlite")

    class CommitFails:  # the row inserted, the folder renamed into place, then the commit fails
        @contextlib.contextmanager
        def adding(self, *args):
            with db.adding(*args):
                yield
                raise OSError("disk full at the commit")

    with pytest.raises(OSError, match="disk full at the commit"):
        write_trial(tmp_path / "a", result, track, db=CommitFails())
    assert [p.name for p in tmp_path.iterdir()] == [
        "trials.sqlite"
    ] and db.trials() == []  # folder taken back, row rolled back
    closed = TrialsDB(tmp_path / "closed.sqlite")
    closed.close()
    with pytest.raises(Exception, match="closed database"):
        write_trial(tmp_path / "b", result, track, db=closed)  # the row cannot be inserted: no folder
    assert sorted(p.name for p in tmp_path.iterdir()) == ["closed.sqlite", "trials.sqlite"]
    summary = write_trial(tmp_path / "c", result, track, db=db)
    (row,) = db.trials()
    assert row["folder"] == str(tmp_path / "c") and row["fitness"] == summary["fitness"]
    assert {p.name for p in (tmp_path / "c").iterdir()} == {
        "frames.csv",
        "summary.json",
        "trajectory.csv",
        "trajectory.png",
    }


def test_a_trial_on_a_live_mjpeg_camera_writes_its_video_at_the_measured_rate(robotd, tmp_path, camera):
    """The same stream without a fault: the trial is scored, `camera_fps` is the stream's 10 fps (FFmpeg
    says 25) and video.mp4 is written at it."""
    registry = uploaded(robotd, tmp_path)
    out = tmp_path / "trials"
    code, text, _ = run(
        "trial",
        "--direction",
        0,
        "--duration",
        2,
        "--rest",
        1,
        "--camera",
        camera.url,
        "--arena",
        write_arena(tmp_path),
        "--output",
        out,
        "--registry",
        registry,
        "--json",
    )
    assert code == 0, text
    (summary,) = json.loads(text)
    assert summary["camera_fps"] == pytest.approx(10.0, abs=0.7)
    video = cv2.VideoCapture(str(Path(summary["folder"]) / summary["video"]))
    assert video.get(cv2.CAP_PROP_FPS) == pytest.approx(summary["camera_fps"], abs=0.01)
    video.release()
    assert len(TrialsDB(out / "trials.sqlite").trials()) == 1


def test_a_camera_that_cannot_be_opened_is_robotctl_s_one_line_not_ffmpeg_s_log(tmp_path):
    """FFmpeg and OpenCV log their own lines about a stream they cannot open ("[tcp @ 0x...] Connection to ...
    failed", "[ WARN:0@0.17] global cap.cpp ..."); robotctl reports it, so they are kept quiet."""
    with socket.socket() as closed:
        closed.bind(("127.0.0.1", 0))
        port = closed.getsockname()[1]  # nothing listens on it once the socket is closed
    code = (
        "from robotctl.calibration.capture import open_source\n"
        f"open_source(camera='http://127.0.0.1:{port}/stream.mjpg')\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("OPENCV_FFMPEG_LOGLEVEL", "OPENCV_LOG_LEVEL")}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env)
    assert result.returncode == 1
    assert "CaptureError: camera http://127.0.0.1" in result.stderr and "cannot open it" in result.stderr
    assert "[tcp @" not in result.stderr and "WARN" not in result.stderr, result.stderr
