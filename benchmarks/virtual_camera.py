"""The virtual lab's camera: render time per frame and the frame rate a client gets from its MJPEG stream,
at 1280x960, with a spider17-sized body (17 boxes) walking in the paper's 4 m x 3 m arena.

    python benchmarks/virtual_camera.py [--seconds 3] [--fps 30]

The camera hangs 3.4 m over the arena of examples/arena.toml, tilted toward its middle, with a lens that
distorts (k1 = -0.2). Render: the median time of the moving things alone (`render_clean`), with blur and
noise (`render`), and the JPEG encoding the stream adds. Served: frames read by `cv2.VideoCapture` from the
stream over `--seconds`, the server asked for `--fps` (above 15, so the figure is what it can sustain).
Tracked: the tracker's position and heading error against the truth on a few of the frames.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from robotctl.calibration.arena import load_arena
from robotctl.calibration.camera import CameraPose, Intrinsics
from robotctl.calibration.pose import detect, detector, grey, solve_camera
from robotctl.host.lab.camera import VirtualCamera, spider_boxes
from robotctl.host.lab.stream import MjpegServer, jpeg
from robotctl.host.tracking.tracker import Tracker

ARENA = Path(__file__).resolve().parent.parent / "examples" / "arena.toml"
LENS = Intrinsics(
    np.array([[1000.0, 0, 639.5], [0, 1000.0, 479.5], [0, 0, 1]]),
    np.array([-0.2, 0.06, 0.0005, -0.0005, 0.0]),
    (1280, 960),
)
POSE = CameraPose.looking_at((2.0, 0.2, 3.4), (2.0, 1.5, 0.0))


def walker(t: float) -> tuple[float, float, float]:
    return 1.5 + 0.05 * t, 1.2 + 0.02 * t, 0.3 + 0.1 * t


def median_ms(function, count: int = 30) -> float:
    times = []
    for _ in range(count):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--fps", type=float, default=30.0)
    args = parser.parse_args()
    arena = load_arena(ARENA)
    height = arena.robot.height_m
    start = time.perf_counter()
    camera = VirtualCamera(arena, LENS, POSE)
    print(f"start-up (rays through the lens, the floor rendered once): {time.perf_counter() - start:.1f} s")
    x, y, heading = walker(0.0)
    boxes, markers = spider_boxes(x, y, heading), [(arena.robot.id, x, y, heading, height)]
    frame = camera.render(boxes, markers)
    clean, full = (
        median_ms(lambda: camera.render_clean(boxes, markers)),
        median_ms(lambda: camera.render(boxes, markers)),
    )
    encode = median_ms(lambda: jpeg(frame))
    print(
        f"render at 1280x960, 17 boxes: {clean:.1f} ms the moving things, {full:.1f} ms with blur and noise, "
        f"+ {encode:.1f} ms JPEG = {full + encode:.1f} ms a frame ({1000 / (full + encode):.0f} fps in one thread)"
    )

    solution = solve_camera(arena, [detect(detector(arena), grey(camera.render([], [])))], LENS.image_size, LENS)
    position, turn = [], []
    for t in np.linspace(0, 20, 6):
        x, y, heading = walker(t)
        fix = Tracker(arena, solution).locate(
            0.0, camera.render(spider_boxes(x, y, heading), [(arena.robot.id, x, y, heading, height)])
        )
        position.append(math.hypot(fix.x - x, fix.y - y) * 1000)
        turn.append(abs(math.degrees(math.remainder(fix.heading - heading, 2 * math.pi))))
    print(
        f"tracked ({fix.marker_px:.0f}-px marker, {len(solution.residuals_mm)} floor markers, worst residual "
        f"{max(solution.residuals_mm.values()):.1f} mm): position error max {max(position):.2f} mm, heading max "
        f"{max(turn):.3f} deg"
    )

    begun = time.monotonic()

    def frames():
        x, y, heading = walker(time.monotonic() - begun)
        return camera.render(spider_boxes(x, y, heading), [(arena.robot.id, x, y, heading, height)])

    with MjpegServer(frames, fps=args.fps) as server:
        capture = cv2.VideoCapture(server.url)
        ok, _ = capture.read()
        count, first = 0, time.perf_counter()
        while ok and time.perf_counter() - first < args.seconds:
            ok, _ = capture.read()
            count += ok
        elapsed = time.perf_counter() - first
        capture.release()
    print(
        f"served: {count / elapsed:.1f} fps read by cv2.VideoCapture({server.url!r}) over {elapsed:.1f} s (asked "
        f"for {args.fps:g})"
    )


if __name__ == "__main__":
    main()
