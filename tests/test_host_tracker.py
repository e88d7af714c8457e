"""The overhead tracker on synthetic videos with exact ground truth (a tilted pinhole camera over a textured
floor with floor markers; the robot's marker 62 mm above the floor; blur, noise and occluded frames)."""

import math

import numpy as np
import pytest
from scene import (
    INTRINSICS,
    POSE,
    WALK_DURATION_S,
    WALK_FPS,
    WALK_OCCLUDED,
    WALK_REST_S,
    arena,
    floor_render,
    heading_error_deg,
    median,
    renderer,
    robot_frames,
    tracked,
    write_arena,
)

from robotctl.calibration.arena import ArenaError, Mounting, load_arena
from robotctl.calibration.camera import (
    CameraError,
    CameraPose,
    Intrinsics,
    project,
    rays_to_plane,
)
from robotctl.calibration.capture import CaptureError, open_source
from robotctl.calibration.pose import detect, detector, grey, solve_camera
from robotctl.core.errors import TrackingError
from robotctl.core.fitness import score
from robotctl.core.trajectory import Trajectory
from robotctl.host.tracking import synthetic
from robotctl.host.tracking.score_video import score_video
from robotctl.host.tracking.tracker import Fix, Tracker
from robotctl.host.trials.trial_record import TrialResult

OCCLUDED = WALK_OCCLUDED
REST_S, DURATION_S, FPS = WALK_REST_S, WALK_DURATION_S, WALK_FPS


@pytest.fixture(scope="module")
def recorded(walk_video):
    """The session's walk video (tests/conftest.py): rest, walk, the marker occluded in OCCLUDED."""
    return walk_video.folder, walk_video.scene, walk_video.truth, walk_video.video


def true_score(truth, direction):
    moving = truth.t >= -1e-9
    return score(Trajectory(truth.t[moving], truth.x[moving], truth.y[moving], truth.heading[moving]), direction)


@pytest.mark.parametrize("calibrated", [False, True], ids=["self-calibrated", "with intrinsics"])
def test_tracked_video_matches_the_ground_truth(recorded, tmp_path, calibrated):
    folder, scene, truth, video = recorded
    if calibrated:
        scene = arena(tmp_path, camera=INTRINSICS)
        assert scene.intrinsics is not None
    result, track = score_video(video, -20.0, scene, start_s=REST_S)
    assert track.camera.self_calibrated is not calibrated
    assert max(track.camera.residuals_mm.values()) < 3.0
    np.testing.assert_allclose(track.camera.pose.centre, (0.4, -0.6, 2.4), atol=0.01)
    fixes = track.fixes
    assert len(fixes) == len(truth.t)
    missing = [i for i, f in enumerate(fixes) if f.status == "missing"]
    assert missing == list(OCCLUDED)  # reported as missing, never invented
    ok = [i for i, f in enumerate(fixes) if f.status == "ok"]
    assert len(ok) == len(fixes) - len(OCCLUDED)
    position = [math.hypot(fixes[i].x - truth.x[i], fixes[i].y - truth.y[i]) for i in ok]
    heading = [heading_error_deg(fixes[i].heading, truth.heading[i]) for i in ok]
    assert median(position) <= 0.001
    assert median(heading) <= 0.2  # the detector's corners alone: 0.3 deg RMS, up to 0.7
    assert result.start.frames == int(REST_S * FPS)
    start_error = heading_error_deg(result.start.heading, truth.heading[0])
    assert start_error < 0.1  # 0.02 deg measured; 0.23 deg with the detector's corners
    assert start_error < 3 * result.start.heading_uncertainty_deg
    expected = true_score(truth, -20.0)
    assert result.score.fitness == pytest.approx(expected.fitness, rel=0.005)  # 0.1 % measured; 1 % before
    assert result.score.fitness > 0.1  # a real walk, not a degenerate comparison


@pytest.mark.parametrize("heading_deg", [10.0, 30.0, 114.6])
def test_the_start_heading_is_unbiased_whatever_the_heading(tmp_path, heading_deg):
    """The detector's corners turn the heading by up to 0.7 deg, by an amount that depends on the heading and
    is the same in every rest frame; the start heading must not inherit it, and its uncertainty must cover
    what is left. Measured here: start-heading error 0.004-0.015 deg and fitness error vs the truth's
    0.02-0.08 %; with the detector's corners alone 0.16-0.25 deg and 0.4-1.2 %."""
    scene = arena(tmp_path)
    truth = synthetic.walk(1.0, 3.0, 10.0, start=(0.2, -0.1), heading0=math.radians(heading_deg), speed_m_s=0.05)
    result = TrialResult.from_track(tracked(scene, truth), -20.0, 3.0)
    start = result.start
    error = heading_error_deg(start.heading, truth.heading[0])
    assert error < 0.1
    assert start.heading_systematic_deg > 3 * start.heading_sem_deg  # the noise alone would claim far too little
    assert error < 3 * start.heading_uncertainty_deg
    assert result.score.fitness == pytest.approx(true_score(truth, -20.0).fitness, rel=0.003)


def test_a_mounted_marker_is_scored_on_the_core(tmp_path):
    """A marker glued turned 25 deg and 2 cm off the core's centre: with the mounting in the arena file the
    trial scores like the truth (the core's path); without it, the start heading is 25 deg off and so is
    the score."""
    mounting = "{yaw_deg = 25.0, x_m = 0.02, y_m = -0.015}"
    (tmp_path / "mounted").mkdir()
    mounted = arena(tmp_path / "mounted", mounting=mounting)
    assert mounted.mounting == Mounting(25.0, 0.02, -0.015)
    truth = synthetic.walk(1.0, 3.0, 10.0, start=(0.1, 0.1), heading0=0.3, speed_m_s=0.05)
    frames = list(robot_frames(mounted, truth))
    expected = true_score(truth, 40.0)
    right = TrialResult.from_track(tracked(mounted, truth, frames), 40.0, 3.0)
    assert heading_error_deg(right.start.heading, truth.heading[0]) < 0.1
    assert math.hypot(right.start.x - truth.x[0], right.start.y - truth.y[0]) < 0.001
    assert right.score.fitness == pytest.approx(expected.fitness, rel=0.01)
    wrong = TrialResult.from_track(tracked(arena(tmp_path), truth, frames), 40.0, 3.0)
    assert heading_error_deg(wrong.start.heading, truth.heading[0]) == pytest.approx(25.0, abs=0.2)
    assert math.hypot(wrong.start.x - truth.x[0], wrong.start.y - truth.y[0]) == pytest.approx(0.025, abs=0.001)
    assert abs(wrong.score.fitness / expected.fitness - 1) > 0.2


def test_a_mounting_is_in_the_core_frame():
    """At heading 90 deg the core frame is the arena's (+y forward): the offset appears as given."""
    mounting = Mounting(yaw_deg=-90.0, x_m=0.02, y_m=0.01)
    x, y, heading = mounting.marker_pose(1.0, 2.0, math.pi / 2)
    assert (x, y, heading) == pytest.approx((1.02, 2.01, 0.0))
    assert mounting.core_pose(x, y, heading) == pytest.approx((1.0, 2.0, math.pi / 2))
    assert Mounting().core_pose(1.0, 2.0, 0.5) == (1.0, 2.0, 0.5)


def test_a_raised_marker_needs_the_ray_to_its_own_plane():
    """Near the edge of the view a floor homography puts a 62-mm-high marker centimetres off; the ray to the
    marker's plane does not."""
    point = np.array([[1.1, 0.8, 0.062]])
    pixel = project(point, INTRINSICS, POSE)
    rays = INTRINSICS.normalized(pixel)
    np.testing.assert_allclose(rays_to_plane(rays, POSE, 0.062)[0], point[0, :2], atol=1e-9)
    on_floor = rays_to_plane(rays, POSE, 0.0)[0]  # what a floor-plane homography computes
    assert np.linalg.norm(on_floor - point[0, :2]) > 0.03


def test_rays_through_distortion_round_trip():
    distorted = Intrinsics(INTRINSICS.matrix, np.array([-0.2, 0.05, 0.001, -0.001, 0.0]), INTRINSICS.image_size)
    points = np.array([[x, y, 0.062] for x in (-1.0, 0.0, 1.0) for y in (-0.7, 0.7)])
    back = rays_to_plane(distorted.normalized(project(points, distorted, POSE)), POSE, 0.062)
    np.testing.assert_allclose(back, points[:, :2], atol=1e-6)


def test_a_jump_no_robot_can_make_is_rejected(tmp_path):
    scene = arena(tmp_path)
    image, canvas = floor_render(POSE)  # the floor, rendered once per test run
    camera = solve_camera(scene, [detect(detector(scene), image)], INTRINSICS.image_size, INTRINSICS)
    tracker = Tracker(scene, camera)

    def frame(x, y):  # the robot painted over the floor: the same pixels as rendering floor and robot afresh
        return renderer().render_over(image, canvas, synthetic.robot_planes(scene, x, y, 0.5), POSE)

    assert tracker.locate(0.0, frame(0.0, 0.0)).status == "ok"
    jumped = tracker.locate(0.1, frame(0.8, 0.0))  # 8 m/s
    assert jumped.status == "rejected" and jumped.x == pytest.approx(0.8, abs=0.01)
    assert tracker.locate(0.2, frame(0.005, 0.0)).status == "ok"  # the last good fix is still the reference


def test_too_few_floor_markers_in_view_is_a_clear_error(tmp_path):
    scene = arena(tmp_path)
    narrow = CameraPose.looking_at((-1.0, -0.6, 1.0), (-1.1, -0.7, 0.0))  # sees marker 10 only
    image, _ = floor_render(narrow, INTRINSICS, 0.004)
    views = [detect(detector(scene), image)]
    with pytest.raises(TrackingError, match=r"1 floor marker\(s\) in view \(10\).*at least 4.*Not seen: 11, 12"):
        solve_camera(scene, views, INTRINSICS.image_size)


def test_a_camera_looking_straight_down_cannot_self_calibrate(tmp_path):
    scene = arena(tmp_path)
    down = CameraPose.looking_at((0.0, 0.0, 2.4), (0.0, 0.0, 0.0))
    image, _ = floor_render(down, INTRINSICS, 0.004)
    views = [detect(detector(scene), image)]
    with pytest.raises(TrackingError, match="straight down.*calibrate camera"):
        solve_camera(scene, views, INTRINSICS.image_size)
    solved = solve_camera(scene, views, INTRINSICS.image_size, INTRINSICS)  # with intrinsics it is fine
    np.testing.assert_allclose(solved.pose.centre, (0.0, 0.0, 2.4), atol=0.01)


def test_unreadable_videos_are_refused(tmp_path):
    with pytest.raises(CaptureError, match="no such video file"):
        open_source(video=tmp_path / "none.mp4")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"\x00not a video" * 100)
    with pytest.raises(CaptureError, match="junk.mp4: (OpenCV cannot open|no frame could be read)"):
        with open_source(video=junk) as source:
            next(source.frames())


def test_a_video_that_ends_before_the_trial_is_refused(recorded):
    folder, scene, truth, video = recorded
    with pytest.raises(TrackingError, match="before the trial's end"):
        score_video(video, 0.0, scene, start_s=REST_S, duration_s=60.0)


@pytest.mark.parametrize(
    "edit, message",
    [
        (
            lambda t: t.replace('dictionary = "DICT_APRILTAG_36h11"', 'dictionary = "DICT_NOPE"'),
            r"field 'dictionary': 'DICT_NOPE' is not an OpenCV ArUco",
        ),
        (
            lambda t: t.replace("[robot_marker]\nid = 0\nsize_m = 0.08\nheight_m = 0.062\n", ""),
            r"field 'robot_marker' is missing",
        ),
        (
            lambda t: t.replace("size_m = 0.08", "size_m = -1"),
            r"field 'robot_marker\.size_m': -1 is not a side in metres, > 0",
        ),
        (lambda t: t.replace("id = 11\n", "id = 10\n"), r"field 'floor_marker': id\(s\) 10 used more than once"),
        (lambda t: t.replace("id = 11\n", "id = 0\n"), r"field 'robot_marker\.id': 0 is also a floor marker"),
        (
            lambda t: t.replace("x = 0.0\n", 'x = "middle"\n', 1),
            r"field 'floor_marker\[2\]\.x': 'middle' is not the square's centre",
        ),
        (
            lambda t: t.replace("height_m = 0.062\n", "height_m = 0.062\nmounting = {yaw = 5.0}\n"),
            r"unknown field 'robot_marker\.mounting\.yaw': did you mean 'yaw_deg'",
        ),
        (
            lambda t: t.replace("height_m = 0.062\n", 'height_m = 0.062\nmounting = {x_m = "left"}\n'),
            r"field 'robot_marker\.mounting\.x_m': 'left' is not a finite number",
        ),
        (
            lambda t: t.replace("height_m = 0.062\n", "height_m = 0.062\nmounting = {yaw_deg = nan}\n"),
            r"field 'robot_marker\.mounting\.yaw_deg': nan is not a finite number",
        ),
        (
            lambda t: t.replace("height_m = 0.062\n", "height_m = 0.062\nmounting = 5\n"),
            r"field 'robot_marker\.mounting': 5 is not a table of yaw_deg, x_m, y_m",
        ),
    ],
)
def test_bad_arena_files_name_the_field(tmp_path, edit, message):
    path = write_arena(tmp_path)
    path.write_text(edit(path.read_text()))
    with pytest.raises(ArenaError, match=message) as refused:
        load_arena(path)
    assert str(refused.value).startswith(str(path))


def test_the_registry_marker_id_keeps_the_arenas_mounting(tmp_path):
    scene = arena(tmp_path, mounting="{yaw_deg = 90.0}")
    assert scene.with_robot_id(7).mounting == Mounting(90.0) and scene.with_robot_id(7).robot.id == 7
    assert arena(tmp_path).mounting == Mounting()


def test_an_arena_needs_four_floor_markers_and_a_readable_camera_file(tmp_path):
    with pytest.raises(ArenaError, match="is not at least 4 floor markers spread over the floor"):
        arena(tmp_path, floor=[(10, 0, 0), (11, 1, 0), (12, 0, 1)])
    path = write_arena(tmp_path)
    path.write_text('camera = "nowhere.toml"\n' + path.read_text())
    with pytest.raises(CameraError, match="nowhere.toml: cannot read camera file"):
        load_arena(path)
    (tmp_path / "bad.toml").write_text("image_size = [640, 480]\nmatrix = [[1, 0], [0, 1]]\n")
    path.write_text(path.read_text().replace("nowhere.toml", "bad.toml"))
    with pytest.raises(CameraError, match="field 'matrix': .* is not a 3 x 3 camera matrix"):
        load_arena(path)


def test_a_fix_reports_the_marker_size_in_pixels(recorded):
    folder, scene, truth, video = recorded
    with open_source(video=video) as source:
        frames = [grey(f) for _, f in zip(range(10), (frame for _, frame in source.frames()))]
    camera = solve_camera(scene, [detect(detector(scene), f) for f in frames], INTRINSICS.image_size)
    fix = Tracker(scene, camera).locate(0.0, frames[0])
    assert isinstance(fix, Fix) and fix.status == "ok"
    assert 25 < fix.marker_px < 45  # 8 cm at about 2.4 m with f = 1000 px


def test_a_robot_that_moved_before_the_start_is_warned_about(recorded):
    from robotctl.host.trials.trial_record import TrialResult

    folder, scene, truth, video = recorded
    result, track = score_video(video, 0.0, scene, start_s=REST_S + 2.0)  # "rest" frames include 2 s of walking
    assert result.start.spread_mm > 10
    assert "the robot moved during the rest period" in result.summary()["warnings"][0]
    still, _ = score_video(video, 0.0, scene, start_s=REST_S)
    assert "warnings" not in still.summary() and isinstance(still, TrialResult)


def test_the_example_arena_loads():
    from pathlib import Path

    example = load_arena(Path(__file__).resolve().parent.parent / "examples" / "arena.toml")
    assert (
        len(example.floor) == 8
        and example.robot.id == 0
        and example.size_m == (4.0, 3.0)
        and example.saved_camera is None
    )


def test_a_marker_that_rises_with_the_gait_is_placed_by_its_size_not_on_the_fixed_plane(tmp_path):
    """A walking core's top rises and falls (the lab's gecko7 rests 6 cm above its joints-at-zero height): on
    the fixed plane z = height_m the fix moves by the parallax, away from the point under the camera; measured
    from the marker's apparent size (less the bias `place` finds with the robot as placed) it stays put."""
    from robotctl.calibration.camera import CameraSolution
    from robotctl.calibration.pose import marker_height

    scene = arena(tmp_path)
    robot = scene.robot
    camera = CameraSolution(INTRINSICS, POSE, {}, False)
    tracker = Tracker(scene, camera)
    half = robot.size_m / 2

    def corners(
        x: float, y: float, z: float
    ) -> np.ndarray:  # ArUco order: top-left, top-right, bottom-right, bottom-left
        square = np.array(
            [[x + half, y + half, z], [x + half, y - half, z], [x - half, y - half, z], [x - half, y + half, z]]
        )
        return project(square, INTRINSICS, POSE)

    placed = corners(0.3, 0.2, robot.height_m)
    assert marker_height(
        rays_to_plane(INTRINSICS.normalized(placed), POSE, robot.height_m), POSE, robot
    ) == pytest.approx(robot.height_m, abs=1e-6)
    raised = corners(0.6, 0.4, robot.height_m + 0.06)
    fixed = tracker.pose_of(0.0, raised)
    assert math.hypot(fixed.x - 0.6, fixed.y - 0.4) > 0.01  # the fixed plane: centimetres off
    tracker.height_bias = 0.0  # what `place` finds on exact corners
    sized = tracker.pose_of(0.0, raised)
    assert math.hypot(sized.x - 0.6, sized.y - 0.4) < 1e-4
