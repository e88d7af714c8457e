"""Printable marker sheets: pages of the right physical size, patterns at exactly their physical size, and
prints that OpenCV reads back (the ChArUco board with all its corners, each marker with its id)."""

import re
import zlib

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image
from scene import write_arena

from robotctl.calibration.charuco import BoardDetector, BoardSpec
from robotctl.calibration.sheets import INCH_M, MarkerError, marker_sheet
from robotctl.host.cli import cli

POINTS_PER_M = 72 / INCH_M
A4 = (0.210, 0.297)


def run(*args):
    return CliRunner().invoke(cli, ["markers", *map(str, args)])


def pdf_pages(path):
    """(MediaBox width, height) per page and the drawn (width, height) of each image, in metres."""
    data = path.read_bytes()
    boxes = [
        (float(w) / POINTS_PER_M, float(h) / POINTS_PER_M)
        for w, h in re.findall(rb"/MediaBox \[ 0 0 ([\d.]+) ([\d.]+) \]", data)
    ]
    images = []
    for stream in re.findall(rb"stream\r?\n(.*?)\r?\nendstream", data, re.DOTALL):
        try:
            content = zlib.decompress(stream)
        except zlib.error:
            continue
        images += [
            (float(w) / POINTS_PER_M, float(h) / POINTS_PER_M)
            for w, h in re.findall(rb"([\d.]+) 0 0\s+-([\d.]+) 0 [\d.]+ cm /I\d+ Do", content)
        ]
    return boxes, images


def dark_extent(image, corners, pad=6):
    """Width and height in pixels of the dark square around detected marker corners."""
    x0, y0 = np.floor(corners.min(axis=0)).astype(int) - pad
    x1, y1 = np.ceil(corners.max(axis=0)).astype(int) + pad
    dark = image[y0:y1, x0:x1] < 128
    rows, columns = np.flatnonzero(dark.any(axis=1)), np.flatnonzero(dark.any(axis=0))
    return columns[-1] - columns[0] + 1, rows[-1] - rows[0] + 1


def test_the_pdf_has_a_page_per_sheet_at_true_scale(tmp_path):
    arena = write_arena(tmp_path)
    result = run("--arena", arena, "--robot-marker", 3, "-o", tmp_path / "print")
    assert result.exit_code == 0, result.output
    pdf = tmp_path / "print" / "markers.pdf"
    assert (
        str(pdf) in result.stdout and "page 1: ChArUco calibration board, 280 x 200 mm on A3 landscape" in result.stdout
    )
    boxes, images = pdf_pages(pdf)
    # the board (280 x 200 mm) needs A3; seven 150-mm floor markers and two 80-mm robot markers fit A4
    assert len(boxes) == 1 + 7 + 2
    np.testing.assert_allclose(boxes[0], (0.420, 0.297), atol=1e-6)
    np.testing.assert_allclose(boxes[1:], [A4] * 9, atol=1e-6)
    np.testing.assert_allclose(images, [(0.28, 0.20)] + [(0.15, 0.15)] * 7 + [(0.08, 0.08)] * 2, atol=1e-6)


def test_a_png_marker_measures_its_size_at_the_files_dpi_and_reads_back(tmp_path):
    arena = write_arena(tmp_path, robot_id=5)
    result = run("--arena", arena, "--no-board", "--format", "png", "--dpi", 300, "-o", tmp_path / "print")
    assert result.exit_code == 0, result.output
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11))
    for name, marker_id, size_m in (("robot-5", 5, 0.08), ("floor-12", 12, 0.15)):
        path = tmp_path / "print" / f"{name}.png"
        assert Image.open(path).info["dpi"] == pytest.approx((300, 300), abs=0.01)
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        assert image.shape == (3507, 2480)  # A4 at 300 dpi
        corners, ids, _ = detector.detectMarkers(image)
        assert ids is not None and ids.ravel().tolist() == [marker_id]
        expected = size_m * 300 / INCH_M
        width, height = dark_extent(image, corners[0].reshape(4, 2))
        assert abs(width - expected) <= 1 and abs(height - expected) <= 1


def test_the_board_png_is_detected_with_every_corner_at_its_square_size(tmp_path):
    spec = BoardSpec(6, 4, 0.03, 0.022)
    result = run(
        "--squares", "6x4", "--square-m", 0.03, "--marker-m", 0.022, "--format", "png", "--dpi", 150, "-o", tmp_path
    )
    assert result.exit_code == 0, result.output
    assert "only the ChArUco board" in result.stderr
    image = cv2.imread(str(tmp_path / "charuco-board.png"), cv2.IMREAD_GRAYSCALE)
    view = BoardDetector(spec).detect(image, "print")
    assert sorted(view.ids) == list(range(spec.corners))
    by_id = dict(zip(view.ids, view.corners))
    np.testing.assert_allclose(np.linalg.norm(by_id[1] - by_id[0]), 0.03 * 150 / INCH_M, atol=0.5)


def test_page_sizes_grow_with_the_marker():
    assert marker_sheet("DICT_APRILTAG_36h11", 1, 0.16, "m", "M", "").page() == ("A4 portrait", 0.210, 0.297)
    assert marker_sheet("DICT_APRILTAG_36h11", 1, 0.22, "m", "M", "").page()[0] == "A3 portrait"
    name, width, height = marker_sheet("DICT_APRILTAG_36h11", 1, 1.2, "m", "M", "").page()
    assert name == f"{width * 1000:.0f} x {height * 1000:.0f} mm" and width > 1.2 and height > 1.2


def test_bad_requests_are_refused(tmp_path):
    assert run("--robot-marker", 3).exit_code == 2
    result = run("--no-board")
    assert result.exit_code == 2 and "nothing to print" in result.stderr
    result = run("--arena", write_arena(tmp_path, robot_id=600))
    assert result.exit_code == 1 and "marker id 600: DICT_APRILTAG_36h11 has ids 0-586" in result.stderr
    result = run("--arena", write_arena(tmp_path), "--robot-marker", 12)
    assert result.exit_code == 1 and "robot marker id 12 is also a floor marker" in result.stderr
    with pytest.raises(MarkerError):
        marker_sheet("DICT_4X4_50", 50, 0.1, "m", "M", "")
