"""Frames served as an MJPEG stream over HTTP, as network cameras serve them: `--camera URL` opens it like one.
The virtual lab serves its camera's frames and the ChArUco board's this way (`camera`), and tests serve any frame
source.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np

JPEG_QUALITY = 90


def jpeg(frame: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    """A frame as the stream sends it."""
    ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("OpenCV could not encode the frame as JPEG")
    return data.tobytes()


class MjpegServer:
    """Frames served as `multipart/x-mixed-replace` JPEGs at `url` (/stream.mjpg), as network cameras do;
    OpenCV's FFmpeg backend opens the URL like a camera. While a client watches, one thread calls `frames`
    once per frame period and encodes the frame (with none, nothing is rendered: the lab's cpus go to its
    physics); every client is sent the newest one, so a slow client skips frames rather than falling behind,
    and rendering does not multiply with the clients."""

    PATH = "/stream.mjpg"
    BOUNDARY = "frame"

    def __init__(
        self,
        frames: Callable[[], np.ndarray],
        host: str = "127.0.0.1",
        port: int = 0,
        fps: float = 15.0,
        quality: int = JPEG_QUALITY,
    ) -> None:
        self._frames, self.period, self.quality = frames, 1.0 / fps, quality
        self._latest: bytes | None = None
        self.count = 0  # frames produced
        self._clients = 0
        self._changed = threading.Condition()
        self._closed = threading.Event()
        self._http = ThreadingHTTPServer((host, port), self._handler())
        self.port = self._http.server_address[1]
        self.url = f"http://{host}:{self.port}{self.PATH}"
        self._threads = [
            threading.Thread(target=self._produce, name="mjpeg-frames", daemon=True),
            threading.Thread(target=self._http.serve_forever, name="mjpeg-http", daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    def _produce(self) -> None:
        """A frame every period on the monotonic clock; a late frame is not made up for with a burst. A
        failing `frames` ends every stream (the camera stalls) and its error is printed by the thread."""
        due = time.monotonic()
        try:
            while not self._closed.is_set():
                with self._changed:
                    if not self._clients:
                        self._changed.wait_for(lambda: self._clients > 0 or self._closed.is_set())
                        due = time.monotonic()
                if self._closed.is_set():
                    break
                data = jpeg(self._frames(), self.quality)
                with self._changed:
                    self._latest, self.count = data, self.count + 1
                    self._changed.notify_all()
                due = max(due + self.period, time.monotonic())
                self._closed.wait(due - time.monotonic())
        finally:
            self._closed.set()
            with self._changed:
                self._changed.notify_all()

    def _watch(self, change: int) -> int:
        """A client came (+1) or went (-1); the frames produced so far (a new client waits for the next)."""
        with self._changed:
            self._clients += change
            self._changed.notify_all()
            return self.count

    def _next(self, seen: int) -> tuple[int, bytes] | None:
        """The newest frame after frame `seen`, waiting for it; None once the server is closed."""
        with self._changed:
            self._changed.wait_for(lambda: self.count > seen or self._closed.is_set())
            return None if self._closed.is_set() else (self.count, self._latest)

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                if self.path != server.PATH:
                    self.send_error(404, f"the stream is at {server.PATH}")
                    return
                self.send_response(200)
                self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={server.BOUNDARY}")
                self.send_header("Cache-Control", "no-cache")
                self.send_header("Connection", "close")
                self.end_headers()
                seen = server._watch(+1)
                try:
                    while (frame := server._next(seen)) is not None:
                        seen, data = frame
                        self.wfile.write(
                            f"--{server.BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: "
                            f"{len(data)}\r\n\r\n".encode()
                        )
                        self.wfile.write(data + b"\r\n")
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client went away
                finally:
                    server._watch(-1)

            def log_message(self, *args) -> None:
                pass  # a camera does not log its clients

        return Handler

    def close(self) -> None:
        self._closed.set()
        with self._changed:
            self._changed.notify_all()
        self._http.shutdown()
        self._http.server_close()
        for thread in self._threads:
            thread.join(timeout=5)

    def __enter__(self) -> MjpegServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
