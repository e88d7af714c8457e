"""A synthetic overhead scene shared by the tracker, scoring and trial tests: an arena file with floor
markers, a tilted pinhole camera over it, videos of a robot walking a known path, and a walk's fixes without a
video (`walked`).

Rendering is the slow part of these tests, so what several tests render is rendered once per test run:
`renderer` and `floor_render` (pure functions of their arguments, cached here, their arrays read-only) and
the `walk_video` session fixture (tests/conftest.py); `robot_frames` paints a robot over the cached floor,
for short trials tracked without a video.

The one shared test module besides tests/support.py: it imports OpenCV and the tracker, which the firmware and
learning tests need not load, and conftest renders the walk video from it in a process of its own."""

from __future__ import annotations

import functools
import inspect
import math
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from robotctl.calibration.arena import Arena, load_arena
from robotctl.calibration.camera import CameraPose, CameraSolution, Intrinsics
from robotctl.host.tracking import synthetic
from robotctl.host.tracking.track import TrialTrack
from robotctl.host.tracking.tracker import Fix, Tracker

INTRINSICS = Intrinsics.guess(1280, 960, 1000.0)
POSE = CameraPose.looking_at((0.4, -0.6, 2.4), (0.0, 0.0, 0.0))
FLOOR = [
    (10, -1.1, -0.8),
    (11, -1.1, 0.8),
    (12, 0.0, -0.8),
    (13, 0.0, 0.8),
    (14, 1.1, -0.8),
    (15, 1.1, 0.8),
    (16, -0.55, 0.0),
]


def write_arena(
    folder: Path, floor=FLOOR, camera: Intrinsics | None = None, robot_id: int = 0, mounting: str | None = None
) -> Path:
    """arena.toml of the scene; `mounting` is the robot marker's mounting line's value, "{yaw_deg = 20.0}"."""
    text = 'dictionary = "DICT_APRILTAG_36h11"\nsize_m = [2.5, 2.0]\n'
    if camera is not None:
        (folder / "camera.toml").write_text(camera.to_toml())
        text += 'camera = "camera.toml"\n'
    text += f"[robot_marker]\nid = {robot_id}\nsize_m = 0.08\nheight_m = 0.062\n"
    if mounting is not None:
        text += f"mounting = {mounting}\n"
    for marker_id, x, y in floor:
        text += (
            f"[[floor_marker]]\nid = {marker_id}\nx = {x}\ny = {y}\nsize_m = 0.15\nyaw_deg = {15.0 * (marker_id % 3)}\n"
        )
    path = folder / "arena.toml"
    path.write_text(text)
    return path


def arena(folder: Path, **kwargs) -> Arena:
    return load_arena(write_arena(folder, **kwargs))


# The walk of the `walk_video` session fixture (tests/conftest.py), which the tracker, scoring and trial tests
# share: 3 s at rest, then 12 s walking, at 10 fps; the marker is occluded in a few frames late in the walk
# (after every frame a trial of tests/test_host_trial.py reads, whose trials must see no missing frame).
WALK_REST_S, WALK_DURATION_S, WALK_FPS = 3.0, 12.0, 10.0
WALK_OCCLUDED = (115, 116, 117, 140)


def truth_walk(rest_s: float = 3.0, duration_s: float = 12.0, fps: float = 10.0) -> synthetic.GroundTruth:
    return synthetic.walk(rest_s, duration_s, fps, start=(-0.3, -0.2), heading0=0.3, speed_m_s=0.05)


def write_video(
    path: Path, scene: Arena, truth: synthetic.GroundTruth, fps: float = 10.0, occluded=(), pose=POSE
) -> Path:
    synthetic.write_video(path, synthetic.overhead_frames(scene, INTRINSICS, pose, truth, occluded=occluded), fps)
    return path


def _key(value):
    """A hashable stand-in for a cache key: poses and intrinsics by their numbers."""
    if isinstance(value, CameraPose):
        return ("pose", np.asarray(value.rvec, float).tobytes(), np.asarray(value.tvec, float).tobytes())
    if isinstance(value, Intrinsics):
        return (
            "intrinsics",
            np.asarray(value.matrix, float).tobytes(),
            np.asarray(value.distortion, float).tobytes(),
            tuple(value.image_size),
        )
    if isinstance(value, (list, tuple)):
        return tuple(_key(v) for v in value)
    return value


def once_per_run(function):
    """functools.cache for functions of poses, intrinsics and plain values: one call per set of argument
    values (defaults filled in, so f() and f(POSE) are the same call)."""
    results = {}
    signature = inspect.signature(function)

    @functools.wraps(function)
    def cached(*args, **kwargs):
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        key = _key(tuple(bound.arguments.items()))
        if key not in results:
            results[key] = function(*bound.args, **bound.kwargs)
        return results[key]

    return cached


def _read_only(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    for array in arrays:
        array.setflags(write=False)  # shared by every test that asks: none may change another's input
    return arrays


@once_per_run
def renderer(intrinsics: Intrinsics = INTRINSICS) -> synthetic.Renderer:
    """The supersample-2 renderer of the tests (its sub-pixel rays take a while to compute), painting each plane
    after the first only inside the box it projects into (`footprints`: quicker for a floor with its markers)."""
    return synthetic.Renderer(intrinsics, 2, footprints=True)


@once_per_run
def _arena_of(floor: tuple) -> Arena:
    with tempfile.TemporaryDirectory() as folder:
        return arena(Path(folder), floor=floor)


@once_per_run
def floor_render(
    pose: CameraPose = POSE,
    intrinsics: Intrinsics = INTRINSICS,
    metres_per_px: float = 0.003,
    floor: tuple = tuple(FLOOR),
) -> tuple[np.ndarray, np.ndarray]:
    """The arena's floor (the markers of `floor`) over (-1.5, -1.2)-(1.5, 1.2) m on a 40-grey background, as
    `renderer(intrinsics).render` draws it: the grey image and its supersampled canvas (for `render_over`,
    which paints a robot on top as a full render of the floor and the robot would). Read-only."""
    planes = synthetic.floor_planes(_arena_of(tuple(floor)), (-1.5, -1.2, 1.5, 1.2), metres_per_px)
    draw = renderer(intrinsics)
    canvas = draw.supersampled(planes, pose, 40.0)
    return _read_only(draw.downsample(canvas), canvas)


def robot_frames(scene: Arena, truth: synthetic.GroundTruth, seed: int = 0) -> Iterator[np.ndarray]:
    """Grey frames of the robot following `truth` (its marker placed by `scene`'s mounting), painted over the
    cached floor (`floor_render`: the floor markers of FLOOR) and recorded as `synthetic.overhead_frames`
    records them: a short trial's frames in seconds, without rendering a floor or encoding a video."""
    image, canvas = floor_render()
    rng = np.random.default_rng(seed)
    for x, y, heading in zip(truth.x, truth.y, truth.heading):
        yield synthetic.recorded(
            renderer().render_over(image, canvas, synthetic.robot_planes(scene, x, y, heading), POSE), rng, 0.7, 3.0
        )


def tracked(scene: Arena, truth: synthetic.GroundTruth, frames: list[np.ndarray] | None = None) -> TrialTrack:
    """Frames of `truth` (default: `robot_frames(scene, truth)`) tracked in `scene` as a trial that starts at
    the truth's t = 0 (the frames before are the rest)."""
    track = TrialTrack(scene)
    for t, frame in zip(truth.t, robot_frames(scene, truth) if frames is None else frames):
        track.add(float(t), frame)
    track.finish()
    return track


def rewritten_video(source: Path, path: Path, edit=lambda index, frame: frame, seconds: float | None = None) -> int:
    """`source` re-encoded to `path`, every frame through `edit(index, frame)`, the first `seconds` of it (all
    by default): a variant of a scene's video without rendering it again. Returns the frames written."""
    import cv2

    capture = cv2.VideoCapture(str(source))
    fps = capture.get(cv2.CAP_PROP_FPS)
    count = None if seconds is None else int(round(seconds * fps)) + 1

    def frames():
        index = 0
        while count is None or index < count:
            ok, frame = capture.read()
            if not ok:
                return
            yield edit(index, frame)
            index += 1

    try:
        return synthetic.write_video(path, frames(), fps)
    finally:
        capture.release()


# A trial's fixes without a video (test_trial_gaps, test_trial_faults): the robot walks this long.
WALKED_S = 12.0  # sample points every 1.2 s


def walked(scene, fps: float, t0: float, lost: range, jitter_s: float = 0.0) -> TrialTrack:
    """A trial's fixes without frames: 1 s at rest, then 5 cm/s along +x for WALKED_S; frame i at
    t0 + i / fps (+- up to `jitter_s`, as a live camera's stamps), the frames `lost` (numbered from the
    start) missing."""
    track = TrialTrack(scene)
    track.tracker = Tracker(scene, CameraSolution(INTRINSICS, POSE, {}, False))  # the camera the summary reports
    track.t0 = track.rest_until = t0
    jitter = np.random.default_rng(1).uniform(-jitter_s, jitter_s, round((WALKED_S + 1) * fps) + 1)
    for i in range(-round(fps), round(WALKED_S * fps) + 1):
        t = t0 + i / fps + jitter[i + round(fps)]
        track.fixes.append(Fix(t, "missing") if i in lost else Fix(t, "ok", 0.05 * max(i / fps, 0.0), 0.0, 0.0, 30.0))
    return track


def video_prefix(source: Path, path: Path, seconds: float) -> Path:
    """The first `seconds` of a video, re-encoded: a shorter video of the same scene without rendering it again."""
    rewritten_video(source, path, seconds=seconds)
    return path


def heading_error_deg(a: float, b: float) -> float:
    return abs(math.degrees((a - b + math.pi) % (2 * math.pi) - math.pi))


def median(values) -> float:
    return float(np.median(np.asarray(values)))
