"""`robotctl calibrate camera`: intrinsics and distortion from views of a ChArUco board, written to
camera.toml; `robotctl markers`: the board and the arena's markers as printable sheets at true scale.

OpenCV and matplotlib are imported inside the commands, so `robotctl --help` loads neither."""

from __future__ import annotations

import queue
import sys
import threading
from dataclasses import asdict, replace
from pathlib import Path

import click

from .common import FOLDER, count_option, echo_json, json_option, path_option


def board_options(f):
    """The ChArUco board: a board TOML and/or its fields (the defaults are BoardSpec's)."""
    options = (
        path_option(
            "--board",
            "board_file",
            help="Board TOML (squares_x, squares_y, square_m, marker_m, dictionary); the options below override it.",
        ),
        click.option("--squares", help="Board squares across x down, e.g. 7x5 (default 7x5)."),
        click.option("--square-m", type=float, help="Board square side in metres (default 0.04)."),
        click.option("--marker-m", type=float, help="Board marker side in metres (default 0.03)."),
        click.option("--board-dictionary", help="Board markers' ArUco dictionary (default DICT_5X5_100)."),
    )
    for option in reversed(options):
        f = option(f)
    return f


def board_spec(
    board_file: Path | None, squares: str | None, square_m: float | None, marker_m: float | None, dictionary: str | None
):
    from ...calibration.charuco import BoardSpec, load_board_spec

    spec = load_board_spec(board_file) if board_file else BoardSpec()
    changes = {
        k: v for k, v in (("square_m", square_m), ("marker_m", marker_m), ("dictionary", dictionary)) if v is not None
    }
    if squares is not None:
        try:
            x, y = (int(v) for v in squares.lower().split("x"))
        except ValueError:
            raise click.BadParameter(
                f"{squares!r} is not squares across x down, e.g. 7x5", param_hint="--squares"
            ) from None
        changes.update(squares_x=x, squares_y=y)
    return replace(spec, **changes)


def _stdin_commands() -> queue.Queue:
    """Lines typed on stdin ("" for Enter, "q"), then "eof", from a background thread."""
    commands: queue.Queue = queue.Queue()

    def read() -> None:
        for line in sys.stdin:
            commands.put(line.strip().lower())
        commands.put("eof")

    threading.Thread(target=read, daemon=True).start()
    return commands


class _Progress:
    """One stderr line per view, with the running totals."""

    def __init__(self, spec) -> None:
        self.spec, self.views, self.corners = spec, 0, 0

    def __call__(self, view, outcome: str) -> None:
        if outcome == "kept":
            self.views += 1
            self.corners += len(view.ids)
            what = f"{len(view.ids)} of {self.spec.corners} corners"
        else:
            what = {"duplicate": "same board pose as an earlier view, not kept", "no board": "no board"}[outcome]
        click.echo(f"  {view.name}: {what} ({self.views} view(s), {self.corners} corners so far)", err=True)


def _print_result(result, output: Path, limit: float) -> None:
    m, d = result.intrinsics.matrix, result.intrinsics.distortion.ravel()
    width, height = result.intrinsics.image_size
    std = result.intrinsics_std
    click.echo(
        f"{output}: {width} x {height} pixels, {result.views_used} views ({result.corners_used} corners), "
        f"RMS reprojection error {result.rms_px:.3f} px (limit {limit:g} px)"
    )
    click.echo(f"  focal       fx {m[0, 0]:.1f} +- {std[0]:.1f}  fy {m[1, 1]:.1f} +- {std[1]:.1f} px")
    click.echo(f"  centre      cx {m[0, 2]:.1f} +- {std[2]:.1f}  cy {m[1, 2]:.1f} +- {std[3]:.1f} px")
    click.echo("  distortion  " + "  ".join(f"{name} {v:+.4f}" for name, v in zip(("k1", "k2", "p1", "p2", "k3"), d)))
    band = sum(result.coverage.band_reached.values())
    click.echo(
        f"  coverage    {result.coverage.fraction:.0%} of the image's cells, corners near {band} of its 4 corners"
    )
    click.echo("  worst views " + ", ".join(f"{name} {e:.3f} px" for name, e in result.worst_views()))
    if result.unusable:
        click.echo(f"  not used    {', '.join(result.unusable)} (too few corners)")


@click.command("camera")
@click.option("--camera", "camera_source", help="Live camera index or URL: Enter grabs a view, q and Enter finishes.")
@path_option("--video", help="A video of the board moved around the view.")
@path_option("--images", kind=FOLDER, help="A folder of images of the board (png, jpg, bmp, tif).")
@path_option(
    "-o", "--output", default=Path("camera.toml"), help="The intrinsics file to write (arena.toml's `camera` names it)."
)
@board_options
@click.option(
    "--max-rms",
    type=click.FloatRange(min=0, min_open=True),
    default=1.0,
    show_default=True,
    help="Refuse a calibration whose RMS reprojection error (pixels) is larger.",
)
@count_option("--max-views", default=40, help="Video and live camera: at most this many views.")
@click.option(
    "--interval",
    type=click.FloatRange(min=0),
    help="Live camera: grab a view every this many seconds instead of on Enter.",
)
@json_option("Print the calibration as JSON.")
def camera(
    camera_source,
    video,
    images,
    output,
    board_file,
    squares,
    square_m,
    marker_m,
    board_dictionary,
    max_rms,
    max_views,
    interval,
    as_json,
) -> None:
    """Calibrate the camera (focal length, principal point, distortion) from views of a ChArUco board;
    writes camera.toml for the arena file's `camera` or `--intrinsics`."""
    from ...calibration import camera_views
    from ...calibration.capture import open_source
    from ...calibration.charuco import BoardDetector, calibrate

    if sum(v is not None for v in (camera_source, video, images)) != 1:
        raise click.UsageError("give one of --camera, --video or --images")
    spec = board_spec(board_file, squares, square_m, marker_m, board_dictionary)
    detector = BoardDetector(spec)
    progress = _Progress(spec)
    click.echo(f"Looking for {spec.describe()}.", err=True)
    if images is not None:
        views = camera_views.views_from_images(images, detector, progress)
    elif video is not None:
        views = camera_views.views_from_video(video, detector, max_views, progress)
    else:
        how = f"a view every {interval:g} s" if interval is not None else "a view each time you press Enter"
        click.echo(
            f"Move the board over the whole view, tilted every way; grabbing {how}; q and Enter to finish.", err=True
        )
        with open_source(camera=camera_source) as source:
            views = camera_views.views_from_camera(
                source.frames(), detector, _stdin_commands(), interval, max_views, source.name, progress
            )
    result = calibrate(views.views, views.image_size, spec, max_rms, source=views.description)
    output.parent.mkdir(parents=True, exist_ok=True)
    output.write_text(result.camera_toml(spec))
    for warning in result.coverage.warnings():
        click.echo(f"warning: {warning}", err=True)
    if as_json:
        echo_json(
            {
                "schema": "robotctl/camera-calibration",
                "version": 1,
                "output": str(output),
                "source": views.description,
                "board": asdict(spec),
                "max_rms_px": max_rms,
                **result.to_dict(),
            }
        )
    else:
        _print_result(result, output, max_rms)


@click.command("markers")
@path_option("--arena", "arena_path", help="An arena file: its floor markers and robot marker get a sheet each.")
@click.option(
    "--robot-marker",
    "robot_ids",
    type=click.IntRange(min=0),
    multiple=True,
    help="Another robot's marker id (a registry marker_id), at the arena's robot marker size; repeatable.",
)
@click.option("--no-board", is_flag=True, help="Leave out the ChArUco calibration board.")
@board_options
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["pdf", "png"]),
    default="pdf",
    show_default=True,
    help="One PDF with a page per sheet, or a PNG file per sheet.",
)
@click.option(
    "--dpi",
    type=click.IntRange(min=72, max=2400),
    default=300,
    show_default=True,
    help="PNG resolution, stored in the files.",
)
@path_option("-o", "--output", kind=FOLDER, default=Path("markers"), help="Folder for the sheets.")
def markers(
    arena_path, robot_ids, no_board, board_file, squares, square_m, marker_m, board_dictionary, fmt, dpi, output
) -> None:
    """Printable sheets at true scale: the ChArUco board for `calibrate camera` and the arena's markers."""
    from ...calibration import sheets as sheets_module
    from ...calibration.arena import load_arena

    if robot_ids and arena_path is None:
        raise click.UsageError("--robot-marker needs --arena (the robot marker's size and dictionary)")
    if no_board and arena_path is None:
        raise click.UsageError("nothing to print: --no-board without --arena")
    sheets = (
        []
        if no_board
        else [sheets_module.board_sheet(board_spec(board_file, squares, square_m, marker_m, board_dictionary))]
    )
    if arena_path is not None:
        sheets += sheets_module.arena_sheets(load_arena(arena_path), robot_ids)
    pages = [f"{s.title}, {s.size_m[0] * 1000:g} x {s.size_m[1] * 1000:g} mm on {s.page()[0]}" for s in sheets]
    if fmt == "pdf":
        click.echo(str(sheets_module.write_pdf(sheets, output / "markers.pdf")))
        for i, page in enumerate(pages, 1):
            click.echo(f"  page {i}: {page}")
    else:
        for path, page in zip(sheets_module.write_pngs(sheets, output, dpi), pages):
            click.echo(f"{path}  {page}, {dpi} dpi")
    click.echo("Print at 100 % / actual size and check each sheet's 10 cm bar with a ruler.", err=True)
    if arena_path is None:
        click.echo("No --arena given: only the ChArUco board.", err=True)
