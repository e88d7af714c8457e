"""`robotctl calibrate arena`: the overhead camera's pose from the floor markers, checked and saved."""

from __future__ import annotations

from itertools import islice
from pathlib import Path

import click

from .common import count_option, echo_json, json_option, path_option


def _frames(camera: str | None, images: tuple[Path, ...], video: Path | None, count: int) -> list:
    import cv2

    from ...calibration.capture import CaptureError, open_source

    if sum(map(bool, (camera, images, video))) != 1:
        raise click.UsageError("give one of --camera, --image (one or more) or --video")
    if images:
        frames = []
        for path in images:
            frame = cv2.imread(str(path))
            if frame is None:
                raise CaptureError(f"{path}: not an image OpenCV can read")
            frames.append(frame)
        return frames
    with open_source(camera=camera, video=video) as source:
        return [frame for _, frame in islice(source.frames(), count)]


@click.command()
@path_option(
    "--arena", "arena_path", default=Path("arena.toml"), help="The arena file: its floor markers locate the camera."
)
@click.option("--camera", help="Camera index or URL.")
@path_option("--image", "images", multiple=True, help="An image of the arena (repeatable).")
@path_option("--video", help="A video of the arena (its first frames are used).")
@count_option("--frames", "count", default=10, help="Frames to average from a camera or video.")
@path_option("-o", "--output", help="Where to save the pose (default: ARENA.pose.toml beside the arena file).")
@json_option("Print the result as JSON.")
def arena(arena_path, camera, images, video, count, output, as_json) -> None:
    """Solve the camera's pose from every floor marker, report each one's residual (mm), save it for the tracker."""
    from dataclasses import replace

    from ...calibration.arena import load_arena, pose_path
    from ...calibration.pose import MAX_RESIDUAL_MM, calibrate_arena
    from ...core.files import write_atomic

    scene = replace(load_arena(arena_path), saved_camera=None)  # calibrating: never start from the old pose
    solution = calibrate_arena(scene, _frames(camera, images, video, count))
    output = output or pose_path(arena_path)
    write_atomic(output, solution.to_toml({"arena": str(arena_path)}).encode())
    if as_json:
        echo_json({"saved": str(output), **solution.to_dict()})
        return
    centre = solution.pose.centre
    click.echo(
        f"camera at x {centre[0]:+.3f} y {centre[1]:+.3f} m, {centre[2]:.3f} m above the floor; focal length "
        f"{solution.intrinsics.focal_px:.1f} px"
        + (
            f" (estimated from the floor, +-{solution.focal_uncertainty:.1%})"
            if solution.self_calibrated
            else " (from the camera calibration)"
        )
    )
    click.echo("floor marker   residual (mm)")
    for marker_id, residual in solution.residuals_mm.items():
        flag = "   <- check its position, size or the camera model" if residual > MAX_RESIDUAL_MM else ""
        click.echo(f"{marker_id:>12}   {residual:8.2f}{flag}")
    worst = max(solution.residuals_mm.values())
    click.echo(f"worst {worst:.2f} mm; saved {output}")
