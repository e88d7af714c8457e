"""Printable sheets at true scale: the ChArUco calibration board and the arena file's floor and robot
markers, one page each, as a PDF or as PNG files.

A page is drawn in metres (matplotlib axes filling a figure of the page's physical size), so the pattern
lands at exactly its physical size: the marker (`cv2.aruco.generateImageMarker`) or board
(`board.generateImage`) image is placed with `imshow(extent=...)` and no interpolation (a PDF embeds it as
is; a PNG samples it nearest-neighbour at the output resolution). Each page carries what it is (id, size,
where it goes), "print at 100 % / actual size" and a 10 cm scale bar to check the print with a ruler. The
page is A4 when the pattern, a white quiet zone of at least one marker cell and the labels fit, else the
smallest ISO A size that holds them (either orientation), else a page of exactly the needed size.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..core.errors import MarkerError
from .arena import Arena, aruco_dictionary
from .charuco import BoardSpec

INCH_M = 0.0254
PAPER_M = {"A4": (0.210, 0.297), "A3": (0.297, 0.420), "A2": (0.420, 0.594), "A1": (0.594, 0.841), "A0": (0.841, 1.189)}
MARGIN_M = 0.012  # from the paper's edge: what most printers cannot print, and some
QUIET_M = 0.008  # white space around a pattern, at least (a marker needs one cell)
TITLE_PITCH_M, LINE_PITCH_M = 0.0065, 0.0048  # 11 pt and 8.5 pt text
BAR_M, BAR_BLOCK_M = 0.100, 0.012  # the scale bar, and the height of its block (ticks and labels)
PDF_PX_PER_M = 10000.0  # a PDF page's pattern images at 0.1 mm per pixel
DEFAULT_DPI = 300
PRINT_NOTE = "Print at 100 % / actual size (not 'fit to page'), then check the 10 cm bar below with a ruler."


@dataclass(frozen=True)
class Sheet:
    """One page: a pattern of `size_m` (width, height) drawn by `pattern(pixels_per_metre)`, with a title
    and lines of text above it; `name` is its PNG file's stem."""

    name: str
    title: str
    lines: tuple[str, ...]
    size_m: tuple[float, float]
    quiet_m: float
    pattern: Callable[[float], np.ndarray]

    def content_m(self) -> tuple[float, float]:
        """The width and height the page needs."""
        side = max(MARGIN_M, self.quiet_m)
        width = max(self.size_m[0], BAR_M + 0.03) + 2 * side
        height = (
            2 * MARGIN_M
            + TITLE_PITCH_M
            + LINE_PITCH_M * len(self.lines)
            + 2 * self.quiet_m
            + self.size_m[1]
            + BAR_BLOCK_M
        )
        return width, height

    def page(self) -> tuple[str, float, float]:
        """The page's name ("A4 portrait"), width and height in metres."""
        need_w, need_h = self.content_m()
        for name, (short, long) in PAPER_M.items():
            for orientation, (w, h) in (("portrait", (short, long)), ("landscape", (long, short))):
                if need_w <= w and need_h <= h:
                    return f"{name} {orientation}", w, h
        w, h = math.ceil(need_w * 1000) / 1000, math.ceil(need_h * 1000) / 1000
        return f"{w * 1000:.0f} x {h * 1000:.0f} mm", w, h


def board_sheet(spec: BoardSpec) -> Sheet:
    board = spec.board()
    width, height = spec.size_m

    def pattern(px_per_m: float) -> np.ndarray:
        return board.generateImage((round(width * px_per_m), round(height * px_per_m)), marginSize=0, borderBits=1)

    lines = (
        (
            f"{spec.squares_x} x {spec.squares_y} squares of {spec.square_m * 1000:g} mm, markers "
            f"{spec.marker_m * 1000:g} mm, {spec.dictionary} (ids 0-{spec.markers - 1}); board {width * 1000:g} x "
            f"{height * 1000:g} mm"
        ),
        (
            f"robotctl calibrate camera --squares {spec.squares_x}x{spec.squares_y} --square-m {spec.square_m:g} "
            f"--marker-m {spec.marker_m:g} --board-dictionary {spec.dictionary}"
        ),
        "Glue the print flat to card, foam board or glass: a bent board spoils the calibration.",
        PRINT_NOTE,
    )
    return Sheet("charuco-board", "ChArUco calibration board", lines, spec.size_m, QUIET_M, pattern)


def marker_sheet(dictionary_name: str, marker_id: int, size_m: float, name: str, title: str, where: str) -> Sheet:
    """An ArUco marker whose black square (border included) is `size_m` wide, its top edge at the page's top."""
    dictionary = aruco_dictionary(dictionary_name)
    available = dictionary.bytesList.shape[0]
    if not 0 <= marker_id < available:
        raise MarkerError(f"marker id {marker_id}: {dictionary_name} has ids 0-{available - 1}")
    cell = size_m / (dictionary.markerSize + 2)

    def pattern(px_per_m: float) -> np.ndarray:
        return cv2.aruco.generateImageMarker(
            dictionary, marker_id, max(round(size_m * px_per_m), dictionary.markerSize + 2), borderBits=1
        )

    lines = (
        f"{dictionary_name} id {marker_id}, black square {size_m * 1000:g} mm (outer edge to outer edge)",
        where,
        PRINT_NOTE,
    )
    return Sheet(name, title, lines, (size_m, size_m), max(QUIET_M, cell), pattern)


def arena_sheets(arena: Arena, robot_ids: Sequence[int] = ()) -> list[Sheet]:
    """The floor markers, then the robot marker (and, at its size, the `robot_ids` of other robots: the
    registry's marker_id overrides the arena file's)."""
    sheets = []
    for m in arena.floor:
        where = (
            f"Flat on the floor, centre at x {m.x:.3f} m, y {m.y:.3f} m; top edge toward "
            f"{m.yaw_deg + 90:g} deg from +x (yaw_deg {m.yaw_deg:g}; 0 = toward +y)"
        )
        sheets.append(marker_sheet(arena.dictionary, m.id, m.size_m, f"floor-{m.id}", f"Floor marker {m.id}", where))
    robot = arena.robot
    where = (
        f"Flat on the core's top ({robot.height_m * 1000:g} mm above the floor), top edge toward the robot's "
        "forward (the core's +y, slot 1)"
    )
    for marker_id in dict.fromkeys([robot.id, *robot_ids]):
        if arena.floor_marker(marker_id):
            raise MarkerError(f"{arena.source}: robot marker id {marker_id} is also a floor marker")
        sheets.append(
            marker_sheet(
                arena.dictionary, marker_id, robot.size_m, f"robot-{marker_id}", f"Robot marker {marker_id}", where
            )
        )
    return sheets


def figure(sheet: Sheet, px_per_m: float):
    """The page as a matplotlib Figure of its physical size, drawn in metres from its bottom-left corner."""
    from matplotlib.figure import Figure

    _, page_w, page_h = sheet.page()
    fig = Figure(figsize=(page_w / INCH_M, page_h / INCH_M))
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    ax.set_autoscale_on(False)
    ax.set_xlim(0, page_w)
    ax.set_ylim(0, page_h)
    top = page_h - MARGIN_M - (page_h - sheet.content_m()[1]) / 2  # the content centred on the page
    ax.text(MARGIN_M, top, sheet.title, fontsize=11, fontweight="bold", va="top")
    for i, line in enumerate(sheet.lines):
        ax.text(MARGIN_M, top - TITLE_PITCH_M - i * LINE_PITCH_M, line, fontsize=8.5, va="top")
    width, height = sheet.size_m
    x0 = (page_w - width) / 2
    y1 = top - TITLE_PITCH_M - LINE_PITCH_M * len(sheet.lines) - sheet.quiet_m
    ax.imshow(
        sheet.pattern(px_per_m),
        cmap="gray",
        vmin=0,
        vmax=255,
        interpolation="none",
        aspect="auto",
        extent=(x0, x0 + width, y1 - height, y1),
    )
    _scale_bar(ax, (page_w - BAR_M) / 2, y1 - height - sheet.quiet_m - 0.004)
    return fig


def _scale_bar(ax, x0: float, y: float) -> None:
    """A 100 mm bar, ticks every 10 mm: measure from the centre of the first tick to that of the last."""
    ax.plot([x0, x0 + BAR_M], [y, y], color="black", linewidth=0.6, solid_capstyle="butt")
    for k in range(11):
        x = x0 + k * BAR_M / 10
        length = 0.004 if k in (0, 5, 10) else 0.0025
        ax.plot([x, x], [y, y + length], color="black", linewidth=0.6, solid_capstyle="butt")
    for k, label in ((0, "0"), (5, "5"), (10, "10 cm")):
        ax.text(x0 + k * BAR_M / 10, y - 0.0015, label, fontsize=7, ha="center", va="top")


def write_pdf(sheets: Sequence[Sheet], path: str | Path) -> Path:
    """All sheets in one PDF, a page each, every page its own size."""
    from matplotlib.backends.backend_pdf import PdfPages

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with PdfPages(path, metadata={"Title": "robotctl markers", "Creator": "robotctl markers"}) as pdf:
        for sheet in sheets:
            pdf.savefig(figure(sheet, PDF_PX_PER_M))
    return path


def write_pngs(sheets: Sequence[Sheet], folder: str | Path, dpi: float = DEFAULT_DPI) -> list[Path]:
    """One PNG per sheet at `dpi`, stored in the file (pHYs) so a printer's "actual size" uses it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for sheet in sheets:
        path = folder / f"{sheet.name}.png"
        figure(sheet, dpi / INCH_M).savefig(path, dpi=dpi, metadata={"Software": "robotctl markers"})
        paths.append(path)
    return paths
