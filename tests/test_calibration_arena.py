"""`robotctl calibrate arena` on rendered views with a known camera pose; the saved pose used by the tracker.

The floor views are rendered once per test run (scene.floor_render) and shared by the tests that use the same one."""

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from scene import (
    FLOOR,
    INTRINSICS,
    POSE,
    WALK_REST_S,
    arena,
    floor_render,
    truth_walk,
    write_arena,
    write_video,
)

from robotctl.calibration.arena import load_arena, pose_path
from robotctl.calibration.camera import CameraPose, Intrinsics
from robotctl.core.errors import TrackingError
from robotctl.host.cli import cli
from robotctl.host.tracking.score_video import score_video

DISTORTED = Intrinsics(INTRINSICS.matrix, np.array([-0.22, 0.06, 0.0008, -0.0005, 0.0]), INTRINSICS.image_size)


def floor_image(path, floor=FLOOR, intrinsics=INTRINSICS, pose=POSE):
    """The floor with the markers of `floor` (scene.FLOOR's, by default), slightly out of focus, as an image file."""
    image, _ = floor_render(pose, intrinsics, 0.003, tuple(floor))
    cv2.imwrite(str(path), cv2.GaussianBlur(image, (0, 0), 0.6))
    return path


def calibrate(*args):
    result = CliRunner().invoke(cli, ["calibrate", "arena", *map(str, args)], catch_exceptions=False)
    return result.exit_code, result.output


def rotation_error_deg(a: CameraPose, b: CameraPose) -> float:
    relative = a.rotation @ b.rotation.T
    return float(np.degrees(np.arccos(np.clip((np.trace(relative) - 1) / 2, -1, 1))))


@pytest.mark.parametrize("intrinsics", [INTRINSICS, DISTORTED], ids=["pinhole", "distorted, with its camera file"])
def test_the_pose_and_floor_residuals_match_the_ground_truth(tmp_path, intrinsics):
    arena_file = write_arena(tmp_path, camera=intrinsics if intrinsics is DISTORTED else None)
    image = floor_image(tmp_path / "arena.png", intrinsics=intrinsics)
    code, out = calibrate("--arena", arena_file, "--image", image, "--json")
    assert code == 0, out
    result = json.loads(out)
    assert result["saved"] == str(pose_path(arena_file))
    assert set(result["residuals_mm"]) == {str(i) for i, _, _ in FLOOR}
    assert max(result["residuals_mm"].values()) < 2.0
    saved = load_arena(arena_file).saved_camera
    np.testing.assert_allclose(saved.pose.centre, POSE.centre, atol=0.005)
    assert rotation_error_deg(saved.pose, POSE) < 0.1
    assert saved.intrinsics.focal_px == pytest.approx(1000.0, rel=0.01)
    np.testing.assert_allclose(saved.intrinsics.distortion, intrinsics.distortion, atol=1e-9)


def test_without_the_camera_file_a_distorted_lens_is_refused(tmp_path):
    arena_file = write_arena(tmp_path)  # no intrinsics: only a distortion-free camera can be estimated
    image = floor_image(tmp_path / "arena.png", intrinsics=DISTORTED)
    code, out = calibrate("--arena", arena_file, "--image", image)
    assert code != 0 and "fit a distortion-free camera only to" in out and "the lens distorts" in out
    assert not pose_path(arena_file).exists()


def test_a_floor_marker_missing_from_the_image_is_named(tmp_path):
    arena_file = write_arena(tmp_path)
    image = floor_image(tmp_path / "arena.png", [m for m in FLOOR if m[0] != 14])  # the arena file still lists 14
    code, out = calibrate("--arena", arena_file, "--image", image)
    assert code != 0 and "floor marker(s) 14 not found in the image(s) (found: 10, 11, 12, 13, 15, 16)" in out
    assert not pose_path(arena_file).exists()


def test_an_unreadable_image_is_refused(tmp_path):
    (tmp_path / "not.png").write_text("no pixels here")
    code, out = calibrate("--arena", write_arena(tmp_path), "--image", tmp_path / "not.png")
    assert code != 0 and "not.png: not an image OpenCV can read" in out


def test_the_tracker_uses_the_saved_pose_and_notices_a_moved_camera(tmp_path, walk_video):
    arena_file = write_arena(tmp_path)
    assert calibrate("--arena", arena_file, "--image", floor_image(tmp_path / "arena.png"))[0] == 0
    scene = load_arena(arena_file)
    # The session's walk video (tests/conftest.py) is this scene from POSE: its rest and 3 s of the walk.
    result, track = score_video(walk_video.video, 0.0, scene, start_s=WALK_REST_S, duration_s=3.0)
    assert track.camera.source == f"saved in {pose_path(arena_file)}"
    moved = CameraPose.looking_at((0.45, -0.6, 2.4), (0.05, 0.0, 0.0))  # bumped 5 cm
    truth = truth_walk(1.0, 1.0)  # the check is on the first frames (the camera-solve window): 2 s are plenty
    bumped = write_video(tmp_path / "bumped.mp4", scene, truth, pose=moved)
    with pytest.raises(
        TrackingError, match=r"the camera has moved since it was calibrated .*run `robotctl calibrate arena` again"
    ):
        score_video(bumped, 0.0, scene, start_s=1.0)
    (tmp_path / "other").mkdir()
    assert arena(tmp_path / "other").saved_camera is None  # no pose file beside it: solved per trial
