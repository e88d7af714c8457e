"""Overhead tracker: frames per second on one core, and localisation error against the marker's size in pixels.

    python benchmarks/tracker.py [--frames 60]

Synthetic frames (robotctl.host.tracking.synthetic: a tilted pinhole camera 2.4 m over a textured floor with floor
markers, blur and noise, the robot marker 62 mm up) with exact ground truth. Speed: the time of
`Tracker.locate` per frame, median over the frames, both while tracking (the marker searched near its last
place) and when it must be found in the whole frame. Error: median position and heading error over a walk.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from scene import POSE, arena

from robotctl.calibration.arena import Marker
from robotctl.calibration.camera import CameraPose, Intrinsics
from robotctl.calibration.pose import detect, detector, grey, solve_camera
from robotctl.host.tracking import synthetic
from robotctl.host.tracking.tracker import Tracker


def frames_and_truth(scene, intrinsics: Intrinsics, pose: CameraPose, count: int, fps: float = 10.0):
    truth = synthetic.walk(0.0, (count - 1) / fps, fps, start=(-0.3, -0.2))
    return [grey(f) for f in synthetic.overhead_frames(scene, intrinsics, pose, truth)], truth


def track(scene, intrinsics, frames, truth, lost: bool = False):
    camera = solve_camera(scene, [detect(detector(scene), f) for f in frames[:5]], intrinsics.image_size, intrinsics)
    tracker = Tracker(scene, camera)
    times, position, heading, sizes = [], [], [], []
    for i, frame in enumerate(frames):
        if lost:
            tracker._last = tracker._last_px = None  # search the whole frame every time
        started = time.perf_counter()
        fix = tracker.locate(truth.t[i], frame)
        times.append(time.perf_counter() - started)
        if fix.status == "ok":
            position.append(math.hypot(fix.x - truth.x[i], fix.y - truth.y[i]))
            heading.append(abs(math.degrees((fix.heading - truth.heading[i] + math.pi) % (2 * math.pi) - math.pi)))
            sizes.append(fix.marker_px)
    return times, position, heading, sizes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    folder = Path(tempfile.mkdtemp())
    print(f"OpenCV {cv2.__version__}, one thread; {args.frames} frames per case\n")
    print("| image | focal px | marker px | tracking: ms/frame (median) | fps | whole-frame search: ms | fps |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for width, height in ((1280, 960), (1920, 1080)):
        intrinsics = Intrinsics.guess(width, height, 1000.0 * width / 1280)
        scene = arena(folder)
        frames, truth = frames_and_truth(scene, intrinsics, POSE, args.frames)
        tracking, _, _, sizes = track(scene, intrinsics, frames, truth)
        searching, *_ = track(scene, intrinsics, frames, truth, lost=True)
        t, s = statistics.median(tracking), statistics.median(searching)
        print(
            f"| {width}x{height} | {intrinsics.focal_px:.0f} | {statistics.median(sizes):.1f} | {t * 1e3:.2f} | "
            f"{1 / t:.0f} | {s * 1e3:.2f} | {1 / s:.0f} |"
        )
    print("\nLocalisation error against marker size (1280x960, camera 2.4 m up, marker size varied)\n")
    print(
        "| marker (m) | marker px | frames found | position error median (mm) | 95th pct (mm) | heading error "
        "median (deg) | 95th pct (deg) |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    intrinsics = Intrinsics.guess(1280, 960, 1000.0)
    for size in (0.03, 0.04, 0.05, 0.065, 0.08, 0.10, 0.12):
        scene = arena(folder)
        scene = replace(scene, robot=Marker(0, size, height_m=0.062))
        frames, truth = frames_and_truth(scene, intrinsics, POSE, args.frames)
        _, position, heading, sizes = track(scene, intrinsics, frames, truth)
        if not position:
            print(f"| {size:.3f} | - | 0/{len(frames)} | - | - | - | - |")
            continue
        p, h = np.array(position) * 1000, np.array(heading)
        print(
            f"| {size:.3f} | {np.median(sizes):.1f} | {len(position)}/{len(frames)} | {np.median(p):.2f} | "
            f"{np.percentile(p, 95):.2f} | {np.median(h):.2f} | {np.percentile(h, 95):.2f} |"
        )


if __name__ == "__main__":
    main()
