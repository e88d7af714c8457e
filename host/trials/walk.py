"""`robotctl walk`: a robot driven through arena points by the camera in the loop.

Each point is a leg. In view at rest, the robot's heading and place choose its gait: of the steerable controllers
it holds, the one whose direction is nearest the point's bearing from its heading. The gait is started with a
heartbeat and steered on the straight way to the point (`camera_loop.to_point`), and stopped (ramped to neutral,
relaxed) once the marker is within the radius of it; the next leg starts from there. A point off the arena's
floor-marker outline is refused before anything moves; a leg that has not arrived by its time limit, a lost
marker (`camera_loop.LOST_S`) or Ctrl-C stops the robot. The walk's folder holds every fix, every signal, a
summary per leg and a plot.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from ...calibration.arena import Arena
from ...calibration.capture import FrameSource
from ...core.contract import GetStatus, List, Start, Stop
from ...core.errors import TrialError
from ...core.guidance import wrap
from ..priority import raised_priority
from ..robots.heartbeat import HEARTBEAT_S, Heartbeat
from ..robots.link import Link
from ..robots.registry import RobotEntry
from ..tracking.track import TrialTrack, start_pose
from ..tracking.tracker import Fix
from .camera_loop import CameraLoop, Sent, caught_up, to_point
from .trial_record import steering_csv


@dataclass(frozen=True)
class WalkPlan:
    points: tuple[tuple[float, float], ...]
    radius_m: float = 0.1
    leg_timeout_s: float = 120.0
    rest_s: float = 2.0  # in view, limp, before each leg: the pose its gait is chosen by


@dataclass
class Leg:
    point: tuple[float, float]
    controller: str
    direction_deg: float
    start: tuple[float, float]  # where the robot stood at rest
    straight_m: float  # from there to the point
    reached: bool = False
    seconds: float = 0.0  # from the start command to arriving (or to the time limit)
    end_distance_m: float = math.nan  # from the last fix to the point


def check_points(points: tuple[tuple[float, float], ...], arena: Arena) -> None:
    """Refuse a point off the floor markers' outline: the camera sees no farther, and the robot must not go."""
    xs, ys = [m.x for m in arena.floor], [m.y for m in arena.floor]
    for x, y in points:
        if not (min(xs) <= x <= max(xs) and min(ys) <= y <= max(ys)):
            raise TrialError(
                f"walk: point {x:g},{y:g} is off the arena ({arena.source}: its floor markers span x {min(xs):g}.."
                f"{max(xs):g} m, y {min(ys):g}..{max(ys):g} m); give points within it"
            )


def nearest_gait(link: Link, heading: float, bearing: float) -> tuple[str, float]:
    """The steerable stored controller whose direction is nearest `bearing` relative to `heading` (radians)."""
    held = {name: c for name, c in link.send(List()).controllers.items() if c.steerable}
    if not held:
        raise TrialError(
            f"{link.name} holds no controller with steering gains: learn them with `robotctl steering learn` and "
            "upload the files it writes"
        )
    wanted = math.degrees(wrap(bearing - heading))
    name = min(held, key=lambda n: abs(wrap(math.radians(held[n].direction_deg - wanted))))
    return name, held[name].direction_deg


def walk(
    link: Link,
    entry: RobotEntry,
    source: FrameSource,
    arena: Arena,
    plan: WalkPlan,
    folder: Path,
    progress: Callable[[str], None] | None = None,
) -> list[Leg]:
    """Every leg of `plan`, recorded in `folder` (written whatever happens: a stopped walk's legs too)."""
    check_points(plan.points, arena)
    track = TrialTrack(arena.with_robot_id(entry.marker_id))
    frames = iter(source.frames())
    legs: list[Leg] = []
    sent: list[Sent] = []
    try:
        with raised_priority():  # the camera in the loop: frames to signals (`host.priority`)
            for point in plan.points:
                legs.append(_leg(link, frames, track, plan, point, sent, progress))
                if not legs[-1].reached:
                    break
    finally:
        _write(folder, plan, legs, track, sent)
    return legs


def _leg(link, frames, track: TrialTrack, plan: WalkPlan, point, sent: list[Sent], progress) -> Leg:
    rest = _rest(frames, track, plan.rest_s)
    pose = start_pose(rest)
    name, direction = nearest_gait(link, pose.heading, math.atan2(point[1] - pose.y, point[0] - pose.x))
    leg = Leg(point, name, direction, (pose.x, pose.y), math.hypot(point[0] - pose.x, point[1] - pose.y))
    loop = CameraLoop(link, to_point(*point))
    heartbeat = Heartbeat(link)
    started = time.time()
    link.send(Start(name=name, duration=plan.leg_timeout_s, heartbeat=True))
    heartbeat.start()
    try:
        for stamp, frame in frames:
            heartbeat.check()
            fix = track.add(stamp, frame)
            now = time.time()
            loop.frame(fix, now)
            leg.seconds = now - started
            if fix is not None and fix.status == "ok":
                leg.end_distance_m = math.hypot(point[0] - fix.x, point[1] - fix.y)
                if loop.follower is not None and leg.end_distance_m <= plan.radius_m:
                    leg.reached = True
            if progress:
                progress(f"to {point[0]:g},{point[1]:g} ({name}): {leg.end_distance_m:.2f} m, {leg.seconds:.0f} s")
            if leg.reached or leg.seconds >= plan.leg_timeout_s:
                break
    finally:
        heartbeat.stop()
        sent.extend(loop.sent)
        link.send(Stop())
    _ended(link)
    return leg


def _rest(frames, track: TrialTrack, rest_s: float) -> list[Fix]:
    """The frames of `rest_s` in view (the robot limp): their good fixes."""
    first, fixes = None, []
    for stamp, frame in frames:
        fix = track.add(stamp, frame)
        first = stamp if first is None else first
        if fix is not None and fix.status == "ok":
            fixes.append(fix)
        if stamp - first >= rest_s and fixes and caught_up(stamp, time.time(), stamp - first - rest_s):
            return fixes
    raise TrialError("walk: the frames ended before the robot was seen at rest")


def _ended(link: Link, timeout_s: float = 10.0) -> None:
    """Wait for the robot's ramp out to end (it reports its trial over)."""
    deadline = time.monotonic() + timeout_s
    while link.send(GetStatus()).running:
        if time.monotonic() > deadline:
            raise TrialError(f"{link.name} still runs {timeout_s:g} s after the stop")
        time.sleep(HEARTBEAT_S)


def _write(folder: Path, plan: WalkPlan, legs: list[Leg], track: TrialTrack, sent: list[Sent]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "fixes.csv").write_text(track.frames_csv())
    (folder / "steering.csv").write_text(steering_csv(sent))
    summary = {"plan": asdict(plan), "legs": [asdict(leg) for leg in legs]}
    (folder / "walk.json").write_text(json.dumps(summary, indent=2) + "\n")
    _plot(folder / "walk.png", plan, legs, track.fixes)


def _plot(path: Path, plan: WalkPlan, legs: list[Leg], fixes: list[Fix]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 5))
    good = [f for f in fixes if f.status == "ok"]
    ax.plot([f.x for f in good], [f.y for f in good], color="tab:blue", lw=1.0, label="tracked path")
    for k, (x, y) in enumerate(plan.points):
        reached = k < len(legs) and legs[k].reached
        ax.add_patch(plt.Circle((x, y), plan.radius_m, fill=False, color="tab:green" if reached else "tab:red"))
        ax.annotate(f"{k + 1}", (x, y), ha="center", va="center", fontsize=8)
    ax.set_aspect("equal")
    ax.set_xlabel("arena x (m)")
    ax.set_ylabel("arena y (m)")
    done = sum(leg.reached for leg in legs)
    ax.set_title(f"walk: {done} of {len(plan.points)} points reached within {100 * plan.radius_m:g} cm")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
