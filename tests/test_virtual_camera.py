"""The virtual lab's overhead camera: its frames are tracked to the truth, a module hides the floor marker
under it, the MJPEG stream opens like a network camera at 1280x960 with a spider17-sized body (its frame
rate is benchmarks/virtual_camera.py's to measure: a timed test fails on a busy machine), and the ChArUco
board it serves calibrates the camera it renders through."""

import math
import time

import cv2
import numpy as np
import pytest
from scene import FLOOR, POSE, arena, heading_error_deg

from robotctl.calibration.camera import Intrinsics
from robotctl.calibration.capture import open_source
from robotctl.calibration.charuco import BoardDetector, BoardSpec, calibrate
from robotctl.calibration.pose import detect, detector, grey, solve_camera
from robotctl.host.lab.camera import Box, CharucoFrames, VirtualCamera, spider_boxes
from robotctl.host.lab.stream import MjpegServer, jpeg
from robotctl.host.tracking.tracker import Tracker

LENS = Intrinsics(
    np.array([[1000.0, 0, 639.5], [0, 1000.0, 479.5], [0, 0, 1]]),
    np.array([-0.2, 0.06, 0.0005, -0.0005, 0.0]),
    (1280, 960),
)
HEIGHT = 0.062  # the marker's face above the floor, as the scene's arena file says


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return arena(tmp_path_factory.mktemp("arena"))


@pytest.fixture(scope="module")
def camera(scene):
    """The arena through a tilted, distorting 1280x960 camera (the floor is rendered here, once)."""
    return VirtualCamera(scene, LENS, POSE, blur_px=0.7, noise=3.0, seed=1)


@pytest.fixture(scope="module")
def solution(scene, camera):
    """The camera pose as a trial solves it: from the floor markers of an empty frame, with the lens's intrinsics."""
    return solve_camera(scene, [detect(detector(scene), grey(camera.render([], [])))], LENS.image_size, LENS)


def test_the_floor_markers_give_the_true_camera(solution):
    assert max(solution.residuals_mm.values()) < 2.0
    np.testing.assert_allclose(solution.pose.centre, POSE.centre, atol=0.002)


@pytest.mark.parametrize("x, y, heading", [(0.2, -0.1, 0.3), (-0.8, 0.5, 2.0), (0.9, 0.6, -1.0), (-0.5, -0.6, 3.0)])
def test_the_tracker_finds_the_robot_marker_at_its_true_pose(scene, camera, solution, x, y, heading):
    """Measured: 0.01-0.12 mm and 0.008-0.07 deg (through the JPEG the stream sends)."""
    frame = camera.render(spider_boxes(x, y, heading), [(scene.robot.id, x, y, heading, HEIGHT)])
    served = cv2.imdecode(np.frombuffer(jpeg(frame), np.uint8), cv2.IMREAD_COLOR)
    fix = Tracker(scene, solution).locate(0.0, served)
    assert fix.status == "ok"
    assert math.hypot(fix.x - x, fix.y - y) < 0.002
    assert heading_error_deg(fix.heading, heading) < 0.2


def test_a_module_over_a_floor_marker_hides_it(scene, camera):
    marker_id, mx, my = FLOOR[2]
    beside = spider_boxes(mx + 0.4, my + 0.3, 0.0)
    module = Box(np.array([0.1, 0.1, 0.06]), np.array([mx, my, 0.03]))
    markers = detector(scene)
    assert marker_id in detect(markers, grey(camera.render(beside, [])))
    assert marker_id not in detect(markers, grey(camera.render(beside + [module], [])))


def test_the_nearer_box_hides_the_farther_whatever_the_order(camera):
    low = Box(np.array([0.3, 0.3, 0.04]), np.array([0.1, 0.1, 0.02]), grey=90.0)
    high = Box(np.array([0.08, 0.08, 0.3]), np.array([0.1, 0.1, 0.15]), grey=250.0)
    first, second = camera.render_clean([low, high], []), camera.render_clean([high, low], [])
    np.testing.assert_array_equal(first, second)
    assert first.max() > 200 and not np.array_equal(first, camera.render_clean([low], []))  # the high box is in front


def test_the_stream_opens_like_a_network_camera(scene, camera):
    """A spider17-sized body walking under the camera, served as fast as it renders: the client reads 1280x960
    frames in time order, and they show the body moving."""
    start = time.monotonic()

    def frames():
        t = time.monotonic() - start
        x, y, heading = 0.05 * t, 0.02 * t, 0.3 + 0.1 * t
        return camera.render(spider_boxes(x, y, heading), [(scene.robot.id, x, y, heading, HEIGHT)])

    with MjpegServer(frames, fps=30.0) as server:
        with open_source(camera=server.url) as source:  # what `--camera URL` opens
            assert source.size == (1280, 960)
            times, seen = [], []
            for t, frame in source.frames():
                assert frame.shape == (960, 1280, 3)
                times.append(t)
                seen.append(frame)
                if len(seen) == 8:
                    break
    assert all(a < b for a, b in zip(times, times[1:]))
    moved = np.abs(seen[-1].astype(int) - seen[0].astype(int)).max(axis=2) > 60  # the body's boxes, not the noise
    assert moved.sum() > 100


def test_an_unknown_path_is_refused_and_closing_ends_the_stream():
    with MjpegServer(lambda: np.zeros((48, 64, 3), np.uint8), fps=50.0) as server:
        capture = cv2.VideoCapture(server.url.replace("stream.mjpg", "other"))
        assert not capture.read()[0]
        capture = cv2.VideoCapture(server.url)
        assert capture.read()[1].shape == (48, 64, 3)
    capture.release()


def test_the_served_board_calibrates_the_camera():
    """15 views of the default board (what `robotctl calibrate camera` looks for), each served as JPEG: the
    focal length within 1 % and k1 within 0.01 of the lens's (measured: 0.1 % and 0.002)."""
    now = [0.0]
    board = CharucoFrames(LENS, BoardSpec().board(), count=15, hold_s=1.0, clock=lambda: now[0])
    detector_ = BoardDetector(BoardSpec())
    views = []
    for i in range(15):
        now[0] = i + 0.5
        assert board.view_index() == i
        frame = cv2.imdecode(np.frombuffer(jpeg(board()), np.uint8), cv2.IMREAD_COLOR)
        views.append(detector_.detect(frame, f"view {i}"))
    result = calibrate(views, LENS.image_size, BoardSpec())
    assert result.intrinsics.focal_px == pytest.approx(LENS.focal_px, rel=0.01)
    assert result.intrinsics.distortion[0] == pytest.approx(LENS.distortion[0], abs=0.01)
    assert result.rms_px < 0.5
