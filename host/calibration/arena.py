"""Arena calibration: place the fixed overhead camera over the arena once, from every floor marker, and
check the setup - each floor marker's residual in millimetres says whether its measured position, its
printed size or the camera model is off. The result is saved for the tracker (`ARENA.pose.toml`), which then
only checks, at each trial, that the camera has not moved.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import replace

import numpy as np

from ..arena import Arena
from ..camera import CameraSolution
from ..tracker import TrackingError, detect, detector, grey, solve_camera

MAX_RESIDUAL_MM = 10.0  # above this a floor marker's position, size or the camera model needs a look


def calibrate_arena(arena: Arena, frames: Iterable[np.ndarray]) -> CameraSolution:
    """The camera's pose from frames of a fixed camera (each floor marker's corners averaged over them).

    Every floor marker of the arena file must be seen: a calibration that silently drops one would hide a
    marker that was moved, covered or misprinted."""
    markers = detector(arena)
    views, size = [], None
    for frame in frames:
        image = grey(frame)
        size = (image.shape[1], image.shape[0])
        views.append(detect(markers, image))
    if not views:
        raise TrackingError("no image to calibrate the arena from")
    seen = set().union(*views)
    missing = [m.id for m in arena.floor if m.id not in seen]
    if missing:
        found = sorted(i for i in seen if arena.floor_marker(i))
        raise TrackingError(
            f"{arena.source}: floor marker(s) {', '.join(map(str, missing))} not found in the image(s) (found: "
            f"{', '.join(map(str, found)) or 'none'}); check that each is in view, uncovered, lit evenly and printed with the right id"
        )
    return replace(solve_camera(arena, views, size, arena.intrinsics), source=f"robotctl calibrate arena over {len(views)} frame(s)")
