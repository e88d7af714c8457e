"""Synthetic camera views with exact ground truth, for the tracker's and the calibration's tests and
benchmarks: textured planes (the floor, a robot's marker plate, a calibration board) seen by a camera with
known intrinsics, distortion and pose.

Each output pixel is supersampled: the viewing ray of every sub-pixel (through the lens distortion, by
OpenCV's undistortPoints) is intersected with each plane and the texture sampled there (cv2.remap), then
the sub-pixels are averaged (cv2.resize INTER_AREA). No homography shortcut, so distortion and the parallax
of a raised marker are rendered as a real camera would see them.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from ...calibration.arena import Arena, marker_corners
from ...calibration.camera import CameraPose, Intrinsics, project
from ...core.errors import OutputError


@dataclass(frozen=True)
class TexturedPlane:
    """A planar texture: texture pixel (u, v) lies at origin + u * axis_u + v * axis_v (arena frame, metres;
    the axes orthogonal); `alpha` (same shape, 0-1) makes parts transparent."""

    texture: np.ndarray  # float32 grey levels 0-255
    origin: np.ndarray
    axis_u: np.ndarray
    axis_v: np.ndarray
    alpha: np.ndarray | None = None


def horizontal_plane(
    texture: np.ndarray,
    centre_xy,
    heading_rad: float,
    metres_per_px: float,
    height_m: float,
    alpha: np.ndarray | None = None,
) -> TexturedPlane:
    """A texture lying flat at `height_m`, centred on `centre_xy`, its top (row 0) toward `heading_rad`."""
    h, w = texture.shape
    up = np.array([math.cos(heading_rad), math.sin(heading_rad), 0.0])
    right = np.array([up[1], -up[0], 0.0])
    axis_u, axis_v = right * metres_per_px, -up * metres_per_px
    origin = np.array([*centre_xy, height_m]) - axis_u * (w - 1) / 2 - axis_v * (h - 1) / 2
    return TexturedPlane(
        texture.astype(np.float32), origin, axis_u, axis_v, None if alpha is None else alpha.astype(np.float32)
    )


def marker_texture(arena: Arena, marker_id: int, size_m: float, margin_m: float, metres_per_px: float) -> np.ndarray:
    """A marker with a white margin (the quiet zone a detector needs), `size_m` the black square's side."""
    side = int(round(size_m / metres_per_px))
    marker = cv2.aruco.generateImageMarker(arena.aruco_dictionary(), marker_id, side, borderBits=1)
    pad = int(round(margin_m / metres_per_px))
    return cv2.copyMakeBorder(marker, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255).astype(np.float32)


class Renderer:
    """Renders planes for one camera; the sub-pixel rays depend on the intrinsics only and are cached.

    `footprints`: each plane after the first is painted only inside the box it projects into (`footprint`), as
    `render_over` paints one, rather than over the whole image: 6-8 times quicker for a floor with its markers.
    The same image, but for a faint rim of a few grey levels around a marker seen from so close that its texels
    are larger than the box's margin."""

    def __init__(self, intrinsics: Intrinsics, supersample: int = 3, footprints: bool = False) -> None:
        self.intrinsics, self.ss, self.footprints = intrinsics, supersample, footprints
        w, h = intrinsics.image_size
        offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
        xs = (np.arange(w)[:, None] + offsets).ravel()
        ys = (np.arange(h)[:, None] + offsets).ravel()
        grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
        self._rays = intrinsics.normalized(grid).reshape(len(ys), len(xs), 2).astype(np.float32)

    def render(self, planes: list[TexturedPlane], pose: CameraPose, background: float = 0.0) -> np.ndarray:
        """Planes are painted in order (later ones in front); grey uint8 image."""
        return self.downsample(self.supersampled(planes, pose, background))

    def supersampled(self, planes: list[TexturedPlane], pose: CameraPose, background: float = 0.0) -> np.ndarray:
        w, h = self.intrinsics.image_size
        canvas = np.full((h * self.ss, w * self.ss), background, np.float32)
        for i, plane in enumerate(planes):
            if i and self.footprints:
                self.paint_footprint(canvas, plane, pose)
            else:
                self._paint(canvas, plane, pose, (0, 0, canvas.shape[1], canvas.shape[0]))
        return canvas

    def render_over(
        self, base: np.ndarray, base_ss: np.ndarray, planes: list[TexturedPlane], pose: CameraPose
    ) -> np.ndarray:
        """`base` (= downsample(base_ss), an earlier render) with planes painted on top, redrawing only the
        box they project into."""
        boxes = np.array([self.footprint(plane, pose) for plane in planes])
        x0, y0 = boxes[:, :2].min(axis=0)
        x1, y1 = boxes[:, 2:].max(axis=0)
        out = base.copy()
        if x1 <= x0 or y1 <= y0:
            return out
        s = self.ss
        region = base_ss[y0 * s : y1 * s, x0 * s : x1 * s].copy()
        for plane in planes:
            self._paint(region, plane, pose, (x0 * s, y0 * s, x1 * s, y1 * s))
        out[y0:y1, x0:x1] = self.downsample(region)
        return out

    def footprint(self, plane: TexturedPlane, pose: CameraPose) -> tuple[int, int, int, int]:
        """The image box the plane projects into (`area` of its corners): all that painting it can change."""
        h, w = plane.texture.shape
        corners = np.array(
            [plane.origin + plane.axis_u * u + plane.axis_v * v for u, v in ((0, 0), (w, 0), (w, h), (0, h))]
        )
        return self.area(corners, pose)

    def area(self, points: np.ndarray, pose: CameraPose) -> tuple[int, int, int, int]:
        """The image box (x0, y0, x1, y1, output pixels) that points (arena frame, rows) project into, padded for
        the lens's bending of the edges between them, clipped to the image."""
        px = project(points, self.intrinsics, pose)
        width, height = self.intrinsics.image_size
        x0, y0 = np.floor(px.min(axis=0)).astype(int) - 3
        x1, y1 = np.ceil(px.max(axis=0)).astype(int) + 3
        return max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)

    def paint_footprint(
        self, canvas: np.ndarray, plane: TexturedPlane, pose: CameraPose, offset: tuple[int, int] = (0, 0)
    ) -> None:
        """The plane painted over its `footprint` only, in place: `canvas` holds the supersampled image's
        sub-pixels from output pixel `offset` (x, y) on, that footprint included."""
        x0, y0, x1, y1 = self.footprint(plane, pose)
        if x1 > x0 and y1 > y0:
            s, (ox, oy) = self.ss, offset
            view = canvas[(y0 - oy) * s : (y1 - oy) * s, (x0 - ox) * s : (x1 - ox) * s]  # painted in place
            self._paint(view, plane, pose, (x0 * s, y0 * s, x1 * s, y1 * s))

    def rays(self, box: tuple[int, int, int, int]) -> np.ndarray:
        """The viewing rays of the sub-pixels in `box` (x0, y0, x1, y1 of the supersampled image): x, y in the
        camera frame at z = 1, float32; for what is drawn by casting them (the virtual lab's robot boxes)."""
        x0, y0, x1, y1 = box
        return self._rays[y0:y1, x0:x1]

    def _paint(
        self, canvas: np.ndarray, plane: TexturedPlane, pose: CameraPose, box: tuple[int, int, int, int]
    ) -> None:
        """The plane over all of `canvas`: the supersampled image's sub-pixels `box`."""
        x0, y0, x1, y1 = box
        rays = self.rays(box).reshape(-1, 2)
        centre = pose.centre
        directions = np.column_stack([rays, np.ones(len(rays), np.float32)]) @ pose.rotation  # arena-frame rays
        normal = np.cross(plane.axis_u, plane.axis_v)
        denominator = directions @ normal
        with np.errstate(divide="ignore", invalid="ignore"):
            s = ((plane.origin - centre) @ normal) / denominator
        points = centre + s[:, None] * directions - plane.origin
        u = points @ plane.axis_u / (plane.axis_u @ plane.axis_u)
        v = points @ plane.axis_v / (plane.axis_v @ plane.axis_v)
        behind = ~(s > 0)
        u[behind] = v[behind] = -1e6
        shape = (y1 - y0, x1 - x0)
        map_u, map_v = u.reshape(shape).astype(np.float32), v.reshape(shape).astype(np.float32)
        alpha = plane.alpha if plane.alpha is not None else np.ones_like(plane.texture)
        colour = cv2.remap(plane.texture, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        cover = cv2.remap(alpha, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        canvas *= 1 - cover  # the canvas covers exactly the box
        canvas += cover * colour

    def downsample(self, canvas: np.ndarray) -> np.ndarray:
        h, w = canvas.shape[0] // self.ss, canvas.shape[1] // self.ss
        return np.clip(cv2.resize(canvas, (w, h), interpolation=cv2.INTER_AREA), 0, 255).astype(np.uint8)


def floor_planes(
    arena: Arena, extent_m: tuple[float, float, float, float], metres_per_px: float, seed: int = 0
) -> list[TexturedPlane]:
    """A mottled floor over (x0, y0, x1, y1) with the arena's floor markers printed on it."""
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = extent_m
    w, h = int((x1 - x0) / metres_per_px), int((y1 - y0) / metres_per_px)
    noise = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 0.02 / metres_per_px)
    floor = 135 + 35 * noise / (noise.std() + 1e-9)
    planes = [horizontal_plane(floor, ((x0 + x1) / 2, (y0 + y1) / 2), math.pi / 2, metres_per_px, 0.0)]
    for m in arena.floor:
        texture = marker_texture(arena, m.id, m.size_m, m.size_m / 6, metres_per_px)
        planes.append(horizontal_plane(texture, (m.x, m.y), math.radians(m.yaw_deg) + math.pi / 2, metres_per_px, 0.0))
    return planes


def robot_planes(
    arena: Arena, x: float, y: float, heading_rad: float, metres_per_px: float = 0.001
) -> list[TexturedPlane]:
    """A robot (its core at x, y, heading) seen from above: four grey limbs below the core and the marker on
    the core's white top, placed as the arena's `mounting` says."""
    limb = np.full((int(0.04 / metres_per_px), int(0.30 / metres_per_px)), 70, np.float32)
    limbs = [horizontal_plane(limb, (x, y), heading_rad + k * math.pi / 2, metres_per_px, 0.02) for k in range(2)]
    m = arena.robot
    top = marker_texture(arena, m.id, m.size_m, m.size_m / 8, metres_per_px)
    mx, my, marker_heading = arena.mounting.marker_pose(x, y, heading_rad)
    return [*limbs, horizontal_plane(top, (mx, my), marker_heading, metres_per_px, m.height_m)]


@dataclass(frozen=True)
class GroundTruth:
    t: np.ndarray  # seconds from the trial's start (negative while resting)
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray  # radians
    visible: np.ndarray  # False where the marker is occluded


def walk(
    rest_s: float,
    duration_s: float,
    fps: float,
    start=(0.0, 0.0),
    heading0: float = 0.3,
    speed_m_s: float = 0.04,
    turn_rad_s: float = 0.02,
    wobble_rad: float = 0.08,
    period_s: float = 2.5,
) -> GroundTruth:
    """A robot resting `rest_s`, then walking a gentle curve with a gait's heading wobble; frames at `fps`."""
    t = np.arange(-rest_s, duration_s + 1e-9, 1.0 / fps)
    moving = np.clip(t, 0, None)
    heading = heading0 + turn_rad_s * moving + wobble_rad * np.sin(2 * np.pi * moving / period_s)
    direction = heading0 + 0.3 + turn_rad_s * moving  # the body crabs: it walks 0.3 rad left of its heading
    dt = np.diff(moving, prepend=0.0)
    x = start[0] + np.cumsum(speed_m_s * dt * np.cos(direction))
    y = start[1] + np.cumsum(speed_m_s * dt * np.sin(direction))
    return GroundTruth(t, x, y, heading, np.ones(len(t), bool))


def recorded(image: np.ndarray, rng: np.random.Generator, blur_px: float, noise: float) -> np.ndarray:
    """A rendered grey view as a camera records it: defocus blur (Gaussian, `blur_px`), then sensor noise
    (Gaussian, `noise` grey levels)."""
    if blur_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), blur_px)
    if noise > 0:
        image = np.clip(image + rng.normal(0, noise, image.shape), 0, 255).astype(np.uint8)
    return image


def overhead_frames(
    arena: Arena,
    intrinsics: Intrinsics,
    pose: CameraPose,
    truth: GroundTruth,
    seed: int = 0,
    blur_px: float = 0.7,
    noise: float = 3.0,
    occluded: tuple[int, ...] = (),
) -> Iterator[np.ndarray]:
    """BGR frames of the robot following `truth`, with defocus blur, sensor noise and, in the `occluded`
    frames, a dark cable lying across the marker."""
    renderer = Renderer(intrinsics, supersample=2)
    extent = arena.size_m or (4.0, 3.0)
    xs = [m.x for m in arena.floor]
    ys = [m.y for m in arena.floor]
    pad = 0.5
    box = (
        (min(xs) - pad, min(ys) - pad, max(xs) + pad, max(ys) + pad)
        if xs
        else (-extent[0] / 2, -extent[1] / 2, extent[0] / 2, extent[1] / 2)
    )
    floor_ss = renderer.supersampled(floor_planes(arena, box, 0.002, seed), pose, background=40.0)
    floor = renderer.downsample(floor_ss)
    rng = np.random.default_rng(seed + 1)
    for i in range(len(truth.t)):
        image = renderer.render_over(
            floor, floor_ss, robot_planes(arena, truth.x[i], truth.y[i], truth.heading[i]), pose
        )
        if i in occluded:
            m = arena.robot
            corners = project(
                marker_corners(
                    *arena.mounting.marker_pose(truth.x[i], truth.y[i], truth.heading[i]), m.size_m, m.height_m
                ),
                intrinsics,
                pose,
            )
            side = float(np.linalg.norm(corners[1] - corners[0]))
            cv2.line(
                image, tuple(int(v) for v in corners[0]), tuple(int(v) for v in corners[2]), 20, max(3, int(side / 3))
            )
        yield cv2.cvtColor(recorded(image, rng, blur_px, noise), cv2.COLOR_GRAY2BGR)


def write_video(path, frames: Iterator[np.ndarray], fps: float) -> int:
    """Write BGR frames to an mp4 (mp4v) or avi (MJPG) file; returns the frame count."""
    writer = None
    count = 0
    for frame in frames:
        if writer is None:
            fourcc = cv2.VideoWriter_fourcc(*("MJPG" if str(path).endswith(".avi") else "mp4v"))
            writer = cv2.VideoWriter(str(path), fourcc, fps, (frame.shape[1], frame.shape[0]))
            if not writer.isOpened():
                raise OutputError(f"{path}: OpenCV cannot write this video")
        writer.write(frame)
        count += 1
    if writer is not None:
        writer.release()
    return count


def charuco_plane(
    board: cv2.aruco.CharucoBoard, pose: CameraPose, metres_per_px: float = 0.0002, margin_m: float = 0.01
) -> TexturedPlane:
    """A ChArUco board (`board.generateImage`, on white paper `margin_m` wide) at `pose`, which maps board
    coordinates (origin at the board's top-left corner, x along its rows, y down its columns, metres) into
    the frame the scene is rendered in; render with the camera at the identity pose for `pose` to be the
    board's pose in the camera's frame, as calibration sees it."""
    squares_x, squares_y = board.getChessboardSize()
    square = board.getSquareLength()
    side = round(square / metres_per_px)
    pad = round(margin_m / metres_per_px)
    image = board.generateImage((squares_x * side, squares_y * side), marginSize=0, borderBits=1)
    texture = cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255).astype(np.float32)
    scale = square / side  # metres per texture pixel, exactly
    rotation = pose.rotation
    # texture pixel (u, v) is centred on board point ((u + 0.5) * scale - margin, (v + 0.5) * scale - margin)
    corner = np.array([(0.5 - pad) * scale, (0.5 - pad) * scale, 0.0])
    origin = rotation @ corner + np.asarray(pose.tvec, float).ravel()
    return TexturedPlane(texture, origin, rotation[:, 0] * scale, rotation[:, 1] * scale)


def board_poses(
    intrinsics: Intrinsics,
    board_size_m: tuple[float, float],
    count: int,
    seed: int = 0,
    max_tilt_deg: float = 40.0,
    fill: tuple[float, float] = (0.3, 0.5),
    spread: float = 1.0,
) -> list[CameraPose]:
    """`count` varied poses (board -> camera) of a board of `board_size_m` wholly in view: the first four
    near the image's corners, the rest spread over it; tilted up to `max_tilt_deg` about a random axis in
    the board's plane, turned up to 30 degrees in it, at a distance where the board spans a `fill` fraction
    of the image's width. `spread` < 1 pulls all of them toward the image centre."""
    rng = np.random.default_rng(seed)
    width, height = intrinsics.image_size
    corners = [(0.1, 0.1), (0.9, 0.1), (0.1, 0.9), (0.9, 0.9)]
    targets = corners + [tuple(rng.uniform(0.15, 0.85, 2)) for _ in range(max(0, count - 4))]
    board_w, board_h = board_size_m
    outline = np.array([[0, 0, 0], [board_w, 0, 0], [board_w, board_h, 0], [0, board_h, 0]], float)
    poses = []
    for fx, fy in targets[:count]:
        tilt_axis = rng.uniform(0, 2 * np.pi)
        tilt = math.radians(rng.uniform(0, max_tilt_deg))
        spin = math.radians(rng.uniform(-30, 30))
        rotation = (
            cv2.Rodrigues(np.array([math.cos(tilt_axis), math.sin(tilt_axis), 0.0]) * tilt)[0]
            @ cv2.Rodrigues(np.array([0.0, 0.0, spin]))[0]
        )
        depth = intrinsics.focal_px * board_w / (rng.uniform(*fill) * width)
        target = np.array([0.5 + (fx - 0.5) * spread, 0.5 + (fy - 0.5) * spread])
        for _ in range(50):  # move toward the centre until the whole board is in view
            ray = intrinsics.normalized(target * (width, height))[0]
            centre = np.array([ray[0] * depth, ray[1] * depth, depth])
            pose = CameraPose(
                cv2.Rodrigues(rotation)[0].ravel(), centre - rotation @ np.array([board_w / 2, board_h / 2, 0.0])
            )
            px = project(outline, intrinsics, pose)
            if np.all(px >= 2) and np.all(px < (width - 2, height - 2)):
                break
            target = 0.5 + (target - 0.5) * 0.95
        poses.append(pose)
    return poses


def charuco_views(
    board: cv2.aruco.CharucoBoard,
    intrinsics: Intrinsics,
    poses: list[CameraPose],
    seed: int = 0,
    blur_px: float = 0.6,
    noise: float = 2.0,
    background: float = 70.0,
) -> Iterator[np.ndarray]:
    """Grey views of the board at each pose (board -> camera) over a plain background, with defocus blur
    and sensor noise."""
    renderer = Renderer(intrinsics, supersample=2)
    width, height = intrinsics.image_size
    base_ss = np.full((height * renderer.ss, width * renderer.ss), background, np.float32)
    base = renderer.downsample(base_ss)
    camera = CameraPose(np.zeros(3), np.zeros(3))
    rng = np.random.default_rng(seed)
    for pose in poses:
        yield recorded(renderer.render_over(base, base_ss, [charuco_plane(board, pose)], camera), rng, blur_px, noise)
