"""Frame sources for the tracker: a live camera (an index or a URL) or a video file, through one
`open_source` call, each yielding (time in seconds, BGR frame).

A live camera's frames are stamped with the host's wall clock (time.time()) when grabbed. A video file's
frames are stamped with their position in the file; with `live=True` the file is played at its own frame
rate from the moment it is opened and stamped on the wall clock, so a recorded video can stand in for the
camera of a real trial.

A live camera is read by a thread of its own into a short queue: `cv2.VideoCapture.read()` on a network
stream that stalls can block for a long time, so the consumer waits on the queue instead and a camera that
delivers no frame for `STALL_S` raises a CaptureError naming it and how long it was silent.

A live camera's frame rate is measured, not asked: FFmpeg reports 25 fps for any MJPEG stream over HTTP
(the stream carries none) and cameras report their nominal rate. `fps` is the median interval between the
stamps of the first `FPS_FRAMES` frames, which `frames()` reads before it yields the first one (until then
`fps` is the rate OpenCV reports and `fps_measured` is False).
"""

from __future__ import annotations

import os
import queue
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from ..core.errors import CaptureError

# A camera that cannot be opened is robotctl's to report, in one line: not FFmpeg's and OpenCV's own log lines
# before it ("[tcp @ 0x...] Connection ... failed", "[ WARN:0@0.17] global cap.cpp..."). Set either variable to
# see them.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET, read when FFmpeg first opens a stream
if "OPENCV_LOG_LEVEL" not in os.environ:
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)

STALL_S = 1.0  # a live camera silent this long has stalled: 10 frame periods at 10 fps, 15 at 15; the tracker
# bridges a lost marker for 2 s, so a trial loses nothing to a shorter hiccup
FPS_FRAMES = 10  # the first frames of a live camera, whose median interval is its frame rate
QUEUE_FRAMES = 8  # frames a live camera's reader holds ahead of the consumer; when full it waits (as read() did)
WAIT_SLICE_S = 0.05  # a wait for a frame (or for room in the queue) looks again this often
URL_OPEN_TIMEOUT_MS, URL_READ_TIMEOUT_MS = 10_000, 5_000  # FFmpeg's own: a stalled read ends after 5 s at most
_END = object()


class FrameSource:
    def __init__(self, capture: cv2.VideoCapture, name: str, is_file: bool, live: bool) -> None:
        self.capture, self.name, self.is_file, self.live = capture, name, is_file, live
        self.fps = capture.get(cv2.CAP_PROP_FPS) or 30.0
        self.fps_measured = is_file  # a file's frame rate is its own; a camera's is measured by frames()
        self.size = (int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        self.opened_at = time.time()
        self._reader: threading.Thread | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE_FRAMES)
        self._closing = threading.Event()

    def frames(self) -> Iterator[tuple[float, np.ndarray]]:
        """(stamp, frame) until the source ends. A live camera: CaptureError when none has come for STALL_S."""
        if not self.is_file:
            yield from self._camera_frames()
            return
        index = 0
        while True:
            ok, frame = self.capture.read()
            if not ok:
                if index == 0:
                    raise CaptureError(f"{self.name}: no frame could be read (not a video OpenCV can decode?)")
                return
            if self.live:
                stamp = self.opened_at + index / self.fps
                delay = stamp - time.time()
                if delay > 0:
                    time.sleep(delay)
            else:
                stamp = index / self.fps
            index += 1
            yield stamp, frame

    def _camera_frames(self) -> Iterator[tuple[float, np.ndarray]]:
        if self._reader is None:
            self._reader = threading.Thread(target=self._read, name=f"capture {self.name}", daemon=True)
            self._reader.start()
        first = []  # the frames that measure the frame rate, yielded once it is known
        while True:
            item = self._next(started=bool(first) or self.fps_measured)
            if item is _END:
                break
            if self.fps_measured:
                yield item
                continue
            first.append(item)
            if len(first) == FPS_FRAMES:
                self._measure(first)
                yield from first
        if first and not self.fps_measured:  # the stream ended before FPS_FRAMES frames: measure on what came
            self._measure(first)
            yield from first
        elif not first and not self.fps_measured:
            raise CaptureError(f"{self.name}: no frame could be read (the stream sends nothing OpenCV can decode?)")

    def _next(self, started: bool):
        """The next (stamp, frame) from the reader, or _END; CaptureError after STALL_S without one."""
        waited_from = time.monotonic()
        while True:
            try:
                item = self._queue.get(timeout=WAIT_SLICE_S)
            except queue.Empty:
                silent = time.monotonic() - waited_from
                if silent >= STALL_S and started:
                    raise CaptureError(
                        f"{self.name}: no frame for {silent:.1f} s (the camera stream stalled; limit {STALL_S:g} s)"
                    ) from None
                if silent >= URL_OPEN_TIMEOUT_MS / 1000:  # not one frame yet: the stream never started
                    raise CaptureError(f"{self.name}: no frame for {silent:.1f} s after it was opened") from None
                continue
            if isinstance(item, BaseException):
                raise CaptureError(f"{self.name}: reading a frame failed: {item}") from item
            return item

    def _measure(self, first: list[tuple[float, np.ndarray]]) -> None:
        intervals = np.diff([stamp for stamp, _ in first])
        if len(intervals) and np.median(intervals) > 0:
            self.fps = float(1.0 / np.median(intervals))
        self.fps_measured = True

    def _read(self) -> None:
        """The reader thread: frames into the queue until the stream ends or the source is closed. It owns
        the capture: it releases it when it stops (releasing it from another thread while read() blocks
        is not safe)."""
        try:
            while not self._closing.is_set():
                ok, frame = self.capture.read()
                if not ok:
                    break
                self._put((time.time(), frame))
        except BaseException as exc:  # OpenCV errors: handed to the consumer
            self._put(exc)
        else:
            self._put(_END)
        finally:
            self.capture.release()

    def _put(self, item) -> None:
        """Into the queue, waiting while it is full, unless the source is being closed."""
        while not self._closing.is_set():
            try:
                self._queue.put(item, timeout=WAIT_SLICE_S)
                return
            except queue.Full:
                continue

    def close(self) -> None:
        if self._reader is None:
            self.capture.release()
            return
        self._closing.set()
        self._reader.join(timeout=1.0)  # a reader blocked in a stalled read() releases the capture when it returns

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
    if isinstance(target, str) and "://" in target:  # a network stream: FFmpeg's timeouts bound a dead one
        capture = cv2.VideoCapture(
            target,
            cv2.CAP_FFMPEG,
            [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, URL_OPEN_TIMEOUT_MS, cv2.CAP_PROP_READ_TIMEOUT_MSEC, URL_READ_TIMEOUT_MS],
        )
    else:
        capture = cv2.VideoCapture(target)
    if not capture.isOpened():
        raise CaptureError(
            f"camera {camera}: cannot open it (check the index or URL and that no other program holds it)"
        )
    return FrameSource(capture, f"camera {camera}", False, True)
