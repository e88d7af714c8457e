"""Camera calibration from synthetic ChArUco views rendered through a camera with known intrinsics and
strong distortion (images, a video, a video standing in for a live camera), and its refusals."""

import json
import queue
import tomllib

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from robotctl.calibration.camera import Intrinsics, load_intrinsics
from robotctl.calibration.camera_views import views_from_camera
from robotctl.calibration.charuco import (
    BoardDetector,
    BoardSpec,
    CalibrationError,
    calibrate,
    load_board_spec,
)
from robotctl.host.cli import cli
from robotctl.host.tracking import synthetic

TRUE = Intrinsics(
    np.array([[1000.0, 0, 636.5], [0, 1000.0, 482.0], [0, 0, 1]]),
    np.array([-0.25, 0.08, 0.001, -0.0005, 0.0]),
    (1280, 960),
)
SPEC = BoardSpec()
VIEWS = 14


def run(*args, stdin=None):
    return CliRunner().invoke(cli, ["calibrate", "camera", *map(str, args)], input=stdin)


@pytest.fixture(scope="module")
def rendered():
    """The views of both fixtures below, rendered in one go (one renderer: its rays through this strongly
    distorting lens take seconds to compute)."""
    spread = synthetic.board_poses(TRUE, SPEC.size_m, VIEWS, seed=1)
    central = synthetic.board_poses(TRUE, SPEC.size_m, 10, seed=2, fill=(0.2, 0.25), spread=0.2)
    views = list(synthetic.charuco_views(SPEC.board(), TRUE, spread + central))
    return views[:VIEWS], views[VIEWS:]


@pytest.fixture(scope="module")
def spread(rendered):
    """Views of the board all over the image (four pushed into its corners), tilted up to 40 degrees."""
    return rendered[0]


@pytest.fixture(scope="module")
def central(rendered):
    """Small views of the board, all near the image centre."""
    return rendered[1]


def write_images(folder, images):
    folder.mkdir()
    for i, image in enumerate(images):
        cv2.imwrite(str(folder / f"view{i:02d}.png"), image)
    return folder


def write_held_video(path, images, frames_per_view=3):
    """Each view held for a few frames, as a hand holds a board still."""
    frames = (cv2.cvtColor(image, cv2.COLOR_GRAY2BGR) for image in images for _ in range(frames_per_view))
    synthetic.write_video(path, frames, fps=6.0)
    return path


def assert_recovered(data, focal_tolerance=0.01):
    matrix = np.array(data["matrix"])
    assert matrix[0, 0] == pytest.approx(1000.0, rel=focal_tolerance)
    assert matrix[1, 1] == pytest.approx(1000.0, rel=focal_tolerance)
    assert abs(matrix[0, 2] - 636.5) < 3 and abs(matrix[1, 2] - 482.0) < 3
    assert data["distortion"][0] == pytest.approx(-0.25, abs=0.01)
    assert 0 < data["rms_px"] < 0.5


def test_images_give_the_true_camera_and_camera_toml(tmp_path, spread):
    folder = write_images(tmp_path / "shots", spread)
    out = tmp_path / "cal" / "camera.toml"
    result = run("--images", folder, "-o", out, "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert_recovered(data, focal_tolerance=0.003)
    assert data["views_used"] == VIEWS and data["views_examined"] == VIEWS
    assert data["corners_used"] == VIEWS * SPEC.corners
    assert set(data["per_view_rms_px"]) == {f"view{i:02d}.png" for i in range(VIEWS)}
    assert data["warnings"] == [] and "warning" not in result.stderr
    assert data["coverage"]["fraction"] > 0.9 and all(data["coverage"]["outer_band"].values())
    loaded = load_intrinsics(out)  # the tracker's reader: the extra fields are ignored
    np.testing.assert_allclose(loaded.matrix, data["matrix"], atol=1e-5)
    np.testing.assert_allclose(loaded.distortion, data["distortion"], atol=1e-7)
    assert loaded.image_size == (1280, 960)
    fields = tomllib.loads(out.read_text())
    assert fields["rms_px"] == pytest.approx(data["rms_px"], abs=1e-4)
    assert fields["views"] == VIEWS
    assert (
        fields["board_squares"] == [7, 5]
        and fields["board_square_m"] == 0.04
        and fields["board_dictionary"] == "DICT_5X5_100"
    )
    assert fields["calibrated"][:2] == "20"


def test_a_video_is_sampled_without_its_near_duplicate_frames(tmp_path, spread):
    video = write_held_video(tmp_path / "board.mp4", spread)
    out = tmp_path / "camera.toml"
    result = run("--video", video, "-o", out)
    assert result.exit_code == 0, result.output
    assert "RMS reprojection error" in result.stdout
    assert "same board pose as an earlier view" in result.stderr
    calibrated = load_intrinsics(out)
    assert calibrated.focal_px == pytest.approx(1000.0, rel=0.01)
    assert tomllib.loads(out.read_text())["views"] == VIEWS  # 3 frames per pose, one view each


def test_a_video_as_the_live_camera_grabbed_by_interval(tmp_path, spread):
    video = write_held_video(tmp_path / "board.avi", spread[:10])
    out = tmp_path / "camera.toml"
    result = run(
        "--camera", video, "--interval", 0, "-o", out, "--json", stdin=""
    )  # stdin closed: the interval goes on
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["views_used"] == 10
    assert_recovered(data)


def test_live_views_are_grabbed_on_enter_until_q(spread):
    commands = queue.Queue()

    def frames():
        for i, image in enumerate(spread[:4]):
            for k in range(5):  # the user presses Enter while the board is held still, then moves it
                if k == 2:
                    commands.put("")
                yield 10.0 * i + k, image
        commands.put("q")
        yield 99.0, spread[5]  # not grabbed: q came first
        raise AssertionError("frames read after q")

    kept = []
    views = views_from_camera(
        frames(), BoardDetector(SPEC), commands, progress=lambda view, outcome: kept.append(outcome)
    )
    assert kept == ["kept"] * 4
    assert [len(v.ids) for v in views.views] == [SPEC.corners] * 4


def test_views_all_in_the_centre_are_calibrated_with_a_coverage_warning(tmp_path, central):
    folder = write_images(tmp_path / "shots", central)
    result = run("--images", folder, "-o", tmp_path / "camera.toml", "--json")
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["coverage"]["fraction"] < 0.5
    assert "top-left" in data["coverage"]["empty_regions"] and "bottom-right" in data["coverage"]["empty_regions"]
    assert not any(data["coverage"]["outer_band"].values())
    assert len(data["warnings"]) == 2
    assert "warning: the views put corners in only" in result.stderr
    assert "none in the top-left" in result.stderr and "where distortion is strongest" in result.stderr


def test_images_without_a_board_are_refused(tmp_path):
    folder = tmp_path / "blank"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"b{i}.jpg"), np.full((480, 640), 128, np.uint8))
    out = tmp_path / "camera.toml"
    result = run("--images", folder, "-o", out)
    assert result.exit_code == 1
    assert f"no ChArUco board found in any of 3 images in {folder}" in result.stderr
    assert "7 x 5 ChArUco board of 40 mm squares with 30 mm DICT_5X5_100 markers" in result.stderr
    assert not out.exists()


def test_board_options_that_do_not_match_the_print_find_no_board(tmp_path, spread):
    folder = write_images(tmp_path / "shots", spread[:2])
    result = run("--images", folder, "--board-dictionary", "DICT_4X4_50", "-o", tmp_path / "camera.toml")
    assert result.exit_code == 1
    assert "no ChArUco board found in any of 2 images" in result.stderr and "DICT_4X4_50" in result.stderr


def test_too_few_views_are_refused(tmp_path, spread):
    folder = write_images(tmp_path / "shots", spread[:5])
    out = tmp_path / "camera.toml"
    result = run("--images", folder, "-o", out)
    assert result.exit_code == 1
    assert "only 5 usable view(s) among 5 images" in result.stderr and "at least 8" in result.stderr
    assert not out.exists()


def test_an_rms_above_the_limit_is_refused_naming_it(tmp_path, spread):
    folder = write_images(tmp_path / "shots", spread[:9])
    out = tmp_path / "camera.toml"
    result = run("--images", folder, "-o", out, "--max-rms", "0.001")
    assert result.exit_code == 1
    message = result.stderr
    assert "RMS reprojection error 0." in message and "above the limit of 0.001 px" in message
    assert "worst views: view0" in message and "--max-rms" in message
    assert not out.exists()


def test_a_view_with_too_few_corners_is_not_used_and_named():
    detector = BoardDetector(SPEC)
    full = detector.detect(np.zeros((10, 10), np.uint8), "empty")
    assert len(full.ids) == 0
    views = [type(full)(f"v{i}", np.random.default_rng(i).uniform(0, 500, (4, 2)), np.arange(4)) for i in range(3)]
    with pytest.raises(
        CalibrationError,
        match=r"only 0 usable view\(s\) among 4 views \(3 show the board; a usable view has at least 6",
    ):
        calibrate([full, *views], (640, 480), SPEC)


def test_the_sources_must_be_one(tmp_path):
    result = run("-o", tmp_path / "camera.toml")
    assert result.exit_code == 2 and "give one of --camera, --video or --images" in result.stderr
    assert run("--images", tmp_path / "nowhere").exit_code == 1


def test_a_board_file_and_its_errors(tmp_path):
    good = tmp_path / "board.toml"
    good.write_text("squares_x = 9\nsquares_y = 6\nsquare_m = 0.03\nmarker_m = 0.022\n")
    assert load_board_spec(good) == BoardSpec(9, 6, 0.03, 0.022)
    bad = tmp_path / "bad.toml"
    bad.write_text("squares = [7, 5]\n")
    with pytest.raises(CalibrationError, match=r"bad.toml: unknown field 'squares'"):
        load_board_spec(bad)
    bad.write_text("square_m = 0.02\n")
    with pytest.raises(
        CalibrationError, match=r"bad.toml: board marker_m: 0.03 must be smaller than square_m \(0.02\)"
    ):
        load_board_spec(bad)
    with pytest.raises(CalibrationError, match="DICT_4X4_50 has 50"):
        BoardSpec(12, 10, dictionary="DICT_4X4_50")
    result = run("--images", tmp_path, "--squares", "7by5")
    assert result.exit_code == 2 and "is not squares across x down" in result.stderr
