"""Movies of simulated runs (sim/video.py): the chase view shows the robot, draws the target line where the
camera's projection puts it and under the robot, and follows the core without turning with its wobble; the
top view and the `--view` option of `robotctl sim eval`. (The default movie's size and frame count:
tests/test_cli.py.)"""

import math
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pybullet
import pybullet_data
import pytest
from click.testing import CliRunner
from pybullet_utils.bullet_client import BulletClient

from robotctl.core.body import load_body
from robotctl.core.controller import load_controller
from robotctl.host.cli import cli
from robotctl.sim.simulator import evaluate
from robotctl.sim.video import ChaseRecorder

FORWARD = Path(__file__).resolve().parent.parent / "examples" / "spider9-forward.json"
SECONDS, FPS = 8.0, 2.5  # the shipped gait moves the core 0.4 m in 8 s; few frames keep the test fast


def read_frames(video: Path) -> list[np.ndarray]:
    """A video's frames, RGB."""
    capture = cv2.VideoCapture(str(video))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            return frames
        frames.append(frame[:, :, ::-1])


@pytest.fixture(scope="module")
def chase(tmp_path_factory):
    """An 8-s chase movie of spider9's shipped gait toward 0 degrees; per frame, the camera and the core."""
    video = tmp_path_factory.mktemp("chase") / "run.mp4"
    recorder = ChaseRecorder(video, 0.0, fps=FPS)
    shots = []

    def observer(world, t):
        frames = recorder.frames
        recorder(world, t)
        if recorder.frames > frames:
            shots.append(
                SimpleNamespace(view=recorder.view, projection=recorder.projection, core=np.array(world.core_pose()))
            )

    evaluate(load_body("spider9"), load_controller(FORWARD), 0.0, SECONDS, observer=observer)
    recorder.close()
    return SimpleNamespace(recorder=recorder, shots=shots, frames=read_frames(video))


def pixel(recorder: ChaseRecorder, shot, point) -> np.ndarray:
    """Where `point` (world x, y, z) is in the frame filmed by `shot`'s camera."""
    recorder.view, recorder.projection = shot.view, shot.projection
    return recorder.project(np.array([point], dtype=float))[0]


def test_the_chase_movie_has_its_size_and_a_frame_every_1_over_fps_s(chase):
    assert len(chase.frames) == chase.recorder.frames == int(SECONDS * FPS) + 1  # both ends included
    assert {f.shape for f in chase.frames} == {(480, 640, 3)}


def test_the_robot_is_in_the_middle_of_the_picture(chase):
    floor = BulletClient(pybullet.DIRECT)
    floor.setAdditionalSearchPath(pybullet_data.getDataPath())
    floor.loadURDF("plane.urdf")  # the world's floor, without the robot
    recorder, last = chase.recorder, chase.shots[-1]
    recorder.view, recorder.projection = last.view, last.projection
    empty, _ = recorder.render(floor)
    floor.disconnect()
    differs = np.abs(chase.frames[-1].astype(int) - empty).max(axis=2) > 40
    assert np.median(np.abs(chase.frames[-1].astype(int) - empty)) < 10  # same camera, same floor
    assert differs[180:300, 240:400].mean() > 0.3  # the robot covers much of the centre


def test_the_target_line_is_on_the_floor_where_the_projection_puts_it_and_under_the_robot(chase):
    recorder, start, last = chase.recorder, chase.shots[0], chase.shots[-1]
    x0, y0, _, heading = start.core  # target 0 degrees: along the start heading
    frame = chase.frames[-1].astype(int)
    for s in (1.0, 1.5):  # beyond the robot
        x, y = np.round(pixel(recorder, last, [x0 + s * math.cos(heading), y0 + s * math.sin(heading), 0.0])).astype(
            int
        )
        assert 0 <= x < 640 and 0 <= y < 480
        patch = frame[y - 2 : y + 3, x - 2 : x + 3]
        assert (patch[:, :, 0] - patch[:, :, 1:].max(axis=2)).max() > 100, f"no red target line at {x}, {y}"
    x, y = np.round(pixel(recorder, last, [*last.core[:2], 0.0])).astype(int)  # the path's end, under the core
    r, g, b = frame[y, x]
    assert not (g > r + 50 and g > b + 50), "the green path is drawn over the robot"


def test_the_camera_follows_the_core_and_turns_slowly(chase):
    recorder, start, last = chase.recorder, chase.shots[0], chase.shots[-1]
    centre = np.array([320, 240])
    offsets = [np.linalg.norm(pixel(recorder, shot, shot.core[:3]) - centre) for shot in chase.shots]
    assert np.linalg.norm(last.core[:2] - start.core[:2]) > 0.3
    assert np.linalg.norm(pixel(recorder, start, last.core[:3]) - centre) > 120  # a fixed camera would lose it
    assert np.median(offsets) < 20 and max(offsets) < 80  # the core sways about the low-passed point
    # The camera's yaw (from its viewing direction) changes smoothly, the core's heading with every step.
    yaw = np.unwrap([math.atan2(-shot.view[2, 1], -shot.view[2, 0]) for shot in chase.shots])
    heading = np.unwrap([shot.core[3] for shot in chase.shots])
    assert np.sqrt(np.mean(np.diff(yaw, 2) ** 2)) < np.sqrt(np.mean(np.diff(heading, 2) ** 2)) / 3


def test_the_top_view_on_request(tmp_path):
    video = tmp_path / "top.mp4"
    result = CliRunner().invoke(
        cli, ["sim", "eval", "spider9", str(FORWARD), "--duration", "1", "--video", str(video), "--view", "top"]
    )
    assert result.exit_code == 0, result.output
    frames = read_frames(video)
    assert len(frames) == 13 and frames[0].shape == (320, 320, 3)  # 1 s at 12.5 frames per second


@pytest.mark.parametrize(
    "args, message",
    [
        (["--video", "{folder}/run.mp4", "--view", "side"], "'side' is not one of 'chase', 'top'"),
        (["--view", "top"], "--view: needs --video"),
        (["--video", "{folder}/run.avi"], "must end in .mp4 or .gif"),
    ],
)
def test_the_video_options_are_checked(tmp_path, args, message):
    args = [a.format(folder=tmp_path) for a in args]
    result = CliRunner().invoke(cli, ["sim", "eval", "spider9", str(FORWARD), "--duration", "1", *args])
    assert result.exit_code != 0 and message in result.output, result.output
