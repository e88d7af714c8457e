"""A synthetic overhead scene shared by the tracker, scoring and trial tests: an arena file with floor
markers, a tilted pinhole camera over it, and videos of a robot walking a known path."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from robotctl.host import synthetic
from robotctl.host.arena import Arena, load_arena
from robotctl.host.camera import CameraPose, Intrinsics

INTRINSICS = Intrinsics.guess(1280, 960, 1000.0)
POSE = CameraPose.looking_at((0.4, -0.6, 2.4), (0.0, 0.0, 0.0))
FLOOR = [(10, -1.1, -0.8), (11, -1.1, 0.8), (12, 0.0, -0.8), (13, 0.0, 0.8), (14, 1.1, -0.8), (15, 1.1, 0.8), (16, -0.55, 0.0)]


def write_arena(folder: Path, floor=FLOOR, camera: Intrinsics | None = None, robot_id: int = 0) -> Path:
    text = 'dictionary = "DICT_APRILTAG_36h11"\nsize_m = [2.5, 2.0]\n'
    if camera is not None:
        (folder / "camera.toml").write_text(camera.to_toml())
        text += 'camera = "camera.toml"\n'
    text += f"[robot_marker]\nid = {robot_id}\nsize_m = 0.08\nheight_m = 0.062\n"
    for marker_id, x, y in floor:
        text += f"[[floor_marker]]\nid = {marker_id}\nx = {x}\ny = {y}\nsize_m = 0.15\nyaw_deg = {15.0 * (marker_id % 3)}\n"
    path = folder / "arena.toml"
    path.write_text(text)
    return path


def arena(folder: Path, **kwargs) -> Arena:
    return load_arena(write_arena(folder, **kwargs))


def truth_walk(rest_s: float = 3.0, duration_s: float = 12.0, fps: float = 10.0) -> synthetic.GroundTruth:
    return synthetic.walk(rest_s, duration_s, fps, start=(-0.3, -0.2), heading0=0.3, speed_m_s=0.05)


def write_video(path: Path, scene: Arena, truth: synthetic.GroundTruth, fps: float = 10.0, occluded=(), pose=POSE) -> Path:
    synthetic.write_video(path, synthetic.overhead_frames(scene, INTRINSICS, pose, truth, occluded=occluded), fps)
    return path


def heading_error_deg(a: float, b: float) -> float:
    return abs(math.degrees((a - b + math.pi) % (2 * math.pi) - math.pi))


def median(values) -> float:
    return float(np.median(np.asarray(values)))
