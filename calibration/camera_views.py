"""Where calibration views come from: a folder of images, frames sampled from a video, or a live camera
grabbed on demand (Enter) or every few seconds. Each source gives a `ViewSet`: the board's corners per view,
the image size and a description for messages.

A video or a live camera shows the same board pose for many frames; such near-duplicates (the same corners
within DUPLICATE_FRACTION of the image diagonal) add nothing but weight on one pose, so they are skipped.
A folder of images is taken as the user chose it: every image counts.
"""

from __future__ import annotations

import queue
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .capture import open_source
from .charuco import BoardDetector, CalibrationError, View

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
DUPLICATE_FRACTION = 0.01  # median corner shift below 1 % of the image diagonal: the same pose
DEFAULT_MAX_VIEWS = 40
CANDIDATES_PER_VIEW = 3  # a video is examined at about this many frames per view wanted


@dataclass
class ViewSet:
    """Every view examined (with or without a board), the image size, and what they are, for messages
    ("images in shots/", "frames of board.mp4")."""

    source: str
    image_size: tuple[int, int] | None = None
    views: list[View] = field(default_factory=list)
    duplicates: int = 0

    @property
    def with_board(self) -> list[View]:
        return [v for v in self.views if len(v.ids)]

    @property
    def description(self) -> str:
        skipped = f", {self.duplicates} near-duplicate(s) skipped" if self.duplicates else ""
        return f"{self.source}{skipped}"

    def add(self, view: View, size: tuple[int, int]) -> None:
        if self.image_size is None:
            self.image_size = size
        elif size != self.image_size:
            raise CalibrationError(
                f"{view.name}: {size[0]} x {size[1]} pixels, the views before it "
                f"{self.image_size[0]} x {self.image_size[1]}: calibrate one camera mode at a time"
            )
        self.views.append(view)


Progress = Callable[[View, str], None]  # a view and what became of it: "kept", "duplicate", "no board"


def is_duplicate(view: View, kept: Sequence[View], image_size: tuple[int, int]) -> bool:
    """The view shows the board where one of `kept` did: most corners in common, barely moved."""
    tolerance = DUPLICATE_FRACTION * float(np.hypot(*image_size))
    for other in kept:
        common, mine, theirs = np.intersect1d(view.ids, other.ids, return_indices=True)
        if len(common) >= 0.5 * len(view.ids):
            shift = np.linalg.norm(view.corners[mine] - other.corners[theirs], axis=1)
            if np.median(shift) < tolerance:
                return True
    return False


def _keep(views: ViewSet, view: View, size: tuple[int, int], progress: Progress | None) -> None:
    """Add a frame's view unless it repeats a kept one."""
    if len(view.ids) and is_duplicate(view, views.with_board, size):
        views.duplicates += 1
        outcome = "duplicate"
    else:
        views.add(view, size)
        outcome = "kept" if len(view.ids) else "no board"
    if progress:
        progress(view, outcome)


def image_files(folder: str | Path) -> list[Path]:
    folder = Path(folder)
    if not folder.is_dir():
        raise CalibrationError(f"{folder}: no such folder of images")
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise CalibrationError(f"{folder}: no images in it (expected files ending in {', '.join(IMAGE_SUFFIXES)})")
    return files


def views_from_images(folder: str | Path, detector: BoardDetector, progress: Progress | None = None) -> ViewSet:
    files = image_files(folder)
    views = ViewSet(f"images in {folder}")
    for path in files:
        image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if image is None:
            raise CalibrationError(f"{path}: OpenCV cannot read this image (damaged, or not an image)")
        view = detector.detect(image, path.name)
        views.add(view, (image.shape[1], image.shape[0]))
        if progress:
            progress(view, "kept" if len(view.ids) else "no board")
    return views


def views_from_video(
    path: str | Path, detector: BoardDetector, max_views: int = DEFAULT_MAX_VIEWS, progress: Progress | None = None
) -> ViewSet:
    """Frames spread over the whole video (about CANDIDATES_PER_VIEW x max_views examined), near-duplicates
    skipped; if more than `max_views` remain, `max_views` of them evenly spread."""
    with open_source(video=path) as source:
        count = int(source.capture.get(cv2.CAP_PROP_FRAME_COUNT))
        step = max(1, count // (CANDIDATES_PER_VIEW * max_views)) if count > 0 else 1
        views = ViewSet(f"frames sampled from {path}")
        for index, (t, frame) in enumerate(source.frames()):
            if index % step == 0:
                _keep(
                    views,
                    detector.detect(frame, f"frame {index} ({t:.2f} s)"),
                    (frame.shape[1], frame.shape[0]),
                    progress,
                )
    boards = views.with_board
    if len(boards) > max_views:
        chosen = {id(boards[i]) for i in np.linspace(0, len(boards) - 1, max_views).round().astype(int)}
        views.views = [v for v in views.views if not len(v.ids) or id(v) in chosen]
    return views


def views_from_camera(
    frames: Iterable[tuple[float, np.ndarray]],
    detector: BoardDetector,
    commands: queue.Queue,
    interval_s: float | None = None,
    max_views: int = DEFAULT_MAX_VIEWS,
    source: str = "camera",
    progress: Progress | None = None,
) -> ViewSet:
    """Views grabbed from live frames: one per "" in `commands` (the user pressed Enter), or, with
    `interval_s`, one every `interval_s` seconds of frame time; "q" in `commands`, the end of the frames or
    `max_views` views end it, and so does "eof" (stdin closed) unless grabbing by interval."""
    views = ViewSet(f"views grabbed from {source}")
    last = None
    for t, frame in frames:
        grab = interval_s is not None and (last is None or t - last >= interval_s)
        while True:
            try:
                command = commands.get_nowait()
            except queue.Empty:
                break
            if command == "q" or (command == "eof" and interval_s is None):
                return views
            grab = grab or command == ""
        if not grab:
            continue
        last = t
        _keep(
            views,
            detector.detect(frame, f"view {len(views.views) + views.duplicates + 1}"),
            (frame.shape[1], frame.shape[0]),
            progress,
        )
        if len(views.with_board) >= max_views:
            break
    return views
