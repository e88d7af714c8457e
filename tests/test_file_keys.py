"""Every TOML file the host side reads refuses a key it does not know, naming the file, the table and the key
(a misspelled key dropped without a word once scored a trial -0.006 where the truth was 0.90); the files the
toolkit writes itself still load."""

from datetime import datetime
from pathlib import Path

import numpy as np
import pytest

from robotctl.calibration.arena import load_arena
from robotctl.calibration.camera import (
    CameraPose,
    CameraSolution,
    Intrinsics,
    load_intrinsics,
    load_solution,
)
from robotctl.calibration.charuco import (
    CORNERS,
    BoardSpec,
    CalibrationResult,
    Coverage,
    load_board_spec,
)
from robotctl.core.errors import (
    ArenaError,
    CalibrationError,
    CameraError,
    GridError,
    RegistryError,
)
from robotctl.host.robots.registry import load_registry
from robotctl.sim.learning.experiment import load_grid

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
INTRINSICS = Intrinsics(
    np.array([[1000.0, 0, 636.5], [0, 1000.0, 482.0], [0, 0, 1]]),
    np.array([-0.25, 0.08, 0.001, -0.0005, 0.0]),
    (1280, 960),
)
BOARD = 'squares_x = 9\nsquares_y = 6\nsquare_m = 0.03\nmarker_m = 0.022\ndictionary = "DICT_5X5_100"\n'
GRID = (
    'bodies = ["gecko7"]\ndirections = [40.0]\nlearners = ["random"]\nrepetitions = 2\nevaluations = 3\n\n'
    "[settings.random]\nbatch = 3\n"
)


def camera_toml() -> str:
    """camera.toml as `robotctl calibrate camera` writes it: the intrinsics and the calibration's record."""
    coverage = Coverage(np.ones((6, 8), bool), {corner: True for corner in CORNERS})
    result = CalibrationResult(INTRINSICS, 0.21, {"view00.png": 0.21}, 24, 1, (), coverage, np.zeros(9))
    return result.camera_toml(BoardSpec(), when=datetime(2024, 5, 1, 12, 0))


def pose_toml(arena: Path) -> str:
    """ARENA.pose.toml as `robotctl calibrate arena` writes it."""
    solution = CameraSolution(
        INTRINSICS, CameraPose.looking_at((0.4, -0.6, 2.4), (0.0, 0.0, 0.0)), {10: 1.5, 11: 0.8}, False
    )
    return solution.to_toml({"arena": str(arena)})


@pytest.fixture
def valid(tmp_path) -> dict[str, str]:
    """Each file format's valid text, by file name, written to tmp_path: the shipped examples and the writers'
    own output (the arena names its camera file and has its saved pose beside it)."""
    texts = {
        "robots.toml": (EXAMPLES / "robots.toml").read_text(),
        "arena.toml": 'camera = "camera.toml"\n' + (EXAMPLES / "arena.toml").read_text(),
        "camera.toml": camera_toml(),
        "arena.pose.toml": pose_toml(tmp_path / "arena.toml"),
        "board.toml": BOARD,
        "grid.toml": GRID,
    }
    for name, text in texts.items():
        (tmp_path / name).write_text(text)
    return texts


def test_the_valid_files_and_the_toolkits_own_output_still_load(tmp_path, valid):
    registry = load_registry(tmp_path / "robots.toml")
    assert [registry.robot(name).marker_id for name in registry.names] == [7, 8]
    arena = load_arena(tmp_path / "arena.toml")
    assert len(arena.floor) == 8 and arena.robot.height_m == 0.062
    np.testing.assert_allclose(arena.intrinsics.distortion, INTRINSICS.distortion)
    assert (
        arena.saved_camera.residuals_mm == {10: 1.5, 11: 0.8}
        and arena.saved_camera.source == f"saved in {tmp_path / 'arena.pose.toml'}"
    )
    np.testing.assert_allclose(load_intrinsics(tmp_path / "camera.toml").matrix, INTRINSICS.matrix)
    assert load_solution(tmp_path / "arena.pose.toml").intrinsics.image_size == (1280, 960)
    assert load_board_spec(tmp_path / "board.toml") == BoardSpec(9, 6, 0.03, 0.022)
    grid = load_grid(tmp_path / "grid.toml")
    assert grid.settings == {"random": {"batch": 3}} and grid.evaluations == 3


def floor_marker_12(text: str) -> str:
    return text.replace(
        "id = 12\nx = 3.85\ny = 0.15\nsize_m = 0.20\n", "id = 12\nx = 3.85\ny = 0.15\nsize_m = 0.20\nyaw = 90.0\n"
    )


# file, misspelling, loader, error, what the message must name besides the file
CASES = {
    "robots.toml top level": (
        "robots.toml",
        lambda t: t.replace("default =", "defualt ="),
        load_registry,
        RegistryError,
        ["unknown field 'defualt'", "did you mean 'default'"],
    ),
    "robots.toml entry": (
        "robots.toml",
        lambda t: t.replace("marker_id = 7", "marker_ld = 7"),
        lambda p: load_registry(p).robot("spider9-a"),
        RegistryError,
        ["unknown field 'robots.spider9-a.marker_ld'", "did you mean 'marker_id'"],
    ),
    "arena top level": (
        "arena.toml",
        lambda t: t.replace("max_speed_m_s =", "max_speed ="),
        load_arena,
        ArenaError,
        ["unknown field 'max_speed'", "did you mean 'max_speed_m_s'"],
    ),
    "arena robot_marker yaw_deg": (
        "arena.toml",
        lambda t: t.replace("height_m = 0.062", "height_m = 0.062\nyaw_deg = 90.0"),
        load_arena,
        ArenaError,
        ["unknown field 'robot_marker.yaw_deg'", "the fields are id, size_m, height_m"],
    ),
    "arena floor_marker": (
        "arena.toml",
        floor_marker_12,
        load_arena,
        ArenaError,
        ["unknown field 'floor_marker[2].yaw'", "did you mean 'yaw_deg'"],
    ),
    "camera.toml": (
        "camera.toml",
        lambda t: t.replace("distortion =", "distortions ="),
        load_intrinsics,
        CameraError,
        ["unknown field 'distortions'", "did you mean 'distortion'"],
    ),
    "camera pose file": (
        "arena.pose.toml",
        lambda t: t.replace("tvec =", "tvecs ="),
        load_solution,
        CameraError,
        ["unknown field 'tvecs'", "did you mean 'tvec'"],
    ),
    "board file": (
        "board.toml",
        lambda t: t.replace("marker_m =", "markers_m ="),
        load_board_spec,
        CalibrationError,
        ["unknown field 'markers_m'", "did you mean 'marker_m'"],
    ),
    "grid top level": (
        "grid.toml",
        lambda t: t.replace("evaluations =", "evaluation ="),
        load_grid,
        GridError,
        ["unknown field 'evaluation'", "did you mean 'evaluations'"],
    ),
    "grid settings": (
        "grid.toml",
        lambda t: t.replace("[settings.random]", "[settings.randon]"),
        load_grid,
        GridError,
        ["unknown field 'settings.randon'", "did you mean 'random'"],
    ),
}


@pytest.mark.parametrize("name, misspell, load, error, named", CASES.values(), ids=CASES.keys())
def test_an_unknown_key_is_refused_naming_file_table_and_key(tmp_path, valid, name, misspell, load, error, named):
    path = tmp_path / name
    text = misspell(valid[name])
    assert text != valid[name]
    path.write_text(text)
    with pytest.raises(error) as refused:
        load(path)
    message = str(refused.value)
    assert message.startswith(str(path)), message
    assert all(fragment in message for fragment in named), message


def test_an_unknown_key_in_the_arenas_camera_file_is_refused_when_the_arena_loads(tmp_path, valid):
    (tmp_path / "camera.toml").write_text(valid["camera.toml"].replace("rms_px =", "rms ="))
    with pytest.raises(CameraError, match=r"camera\.toml: unknown field 'rms': did you mean 'rms_px'"):
        load_arena(tmp_path / "arena.toml")
