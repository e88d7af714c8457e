"""Frame sources for the tracker: a live camera (an index or a URL) or a video file, through one
`open_source` call, each yielding (time in seconds, BGR frame).

A live camera's frames are stamped with the host's wall clock (time.time()) when grabbed. A video file's
frames are stamped with their position in the file; with `live=True` the file is played at its own frame
rate from the moment it is opened and stamped on the wall clock, so a recorded video can stand in for the
camera of a real trial.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from ..core.errors import CaptureError


class FrameSource:
    def __init__(self, capture: cv2.VideoCapture, name: str, is_file: bool, live: bool) -> None:
        self.capture, self.name, self.is_file, self.live = capture, name, is_file, live
        self.fps = capture.get(cv2.CAP_PROP_FPS) or 30.0
        self.size = (int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        self.opened_at = time.time()

    def frames(self) -> Iterator[tuple[float, np.ndarray]]:
        index = 0
        while True:
            ok, frame = self.capture.read()
            if not ok:
                if index == 0:
                    raise CaptureError(f"{self.name}: no frame could be read (not a video OpenCV can decode?)")
                return
            if not self.is_file:
                stamp = time.time()
            elif self.live:
                stamp = self.opened_at + index / self.fps
                delay = stamp - time.time()
                if delay > 0:
                    time.sleep(delay)
            else:
                stamp = index / self.fps
            index += 1
            yield stamp, frame

    def close(self) -> None:
        self.capture.release()

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_source(camera: str | int | None = None, video: str | Path | None = None, live: bool = False) -> FrameSource:
    """`camera`: an index ("0") or a URL (rtsp://, http://); `video`: a file. Exactly one."""
    if (camera is None) == (video is None):
        raise CaptureError("give a camera (index or URL) or a video file, not both or neither")
    if video is not None:
        path = Path(video)
        if not path.is_file():
            raise CaptureError(f"{path}: no such video file")
        capture = cv2.VideoCapture(str(path))
        if not capture.isOpened():
            raise CaptureError(f"{path}: OpenCV cannot open this video (unknown format or damaged file)")
        return FrameSource(capture, str(path), True, live)
    target = int(camera) if str(camera).isdigit() else str(camera)
    capture = cv2.VideoCapture(target)
    if not capture.isOpened():
        raise CaptureError(f"camera {camera}: cannot open it (check the index or URL and that no other program holds it)")
    return FrameSource(capture, f"camera {camera}", False, True)
