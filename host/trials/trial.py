"""A real trial: the robot rests in the camera's view, walks its controller for a direction, is tracked
live, and is scored with the same fitness as in simulation.

Clocks: frames are stamped on the host's clock, the robot logs tick 0 (`start_wall`) on its own. Before the
start the host asks the robot's time a few times and keeps the reply with the shortest round trip: the
offset between the clocks is known to half that round trip, which the summary reports. The trial is started
with a heartbeat, sent from a thread of its own (`heartbeat`), so a host that dies mid-trial stops the robot
and a busy one does not; any failure on the host stops it too.

Faults: a camera that stalls (no frame for capture.STALL_S) refuses the trial and stops the robot; a link that
drops or a robotd that dies refuses it without another word to the robot (robotd's heartbeat watchdog
stops its trial and relaxes the servos; a killed robotd drives nothing). A refused trial writes nothing: the
video is recorded to a hidden temporary file that is removed, and the folder and its database row are written
together by `write_trial` once the trial is scored.
"""

from __future__ import annotations

import contextlib
import enum
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ...calibration.arena import Arena
from ...calibration.capture import FrameSource
from ...core.body import Body
from ...core.contract import (
    Get,
    GetStatus,
    List,
    Log,
    Start,
    Stop,
    StoredController,
    TrialLog,
)
from ...core.controller import parse_controller
from ...core.errors import CaptureError, LinkError, NoReply, TrackingError, TrialError
from ...core.schema import dump
from ..priority import raised_priority
from ..robots.heartbeat import HEARTBEAT_S, Heartbeat
from ..robots.link import Link, RobotRefused
from ..robots.registry import RobotEntry
from ..robots.upload import for_direction
from ..tracking.track import TrialTrack
from ..tracking.tracker import Fix
from .camera_loop import CameraLoop, caught_up, toward
from .trial_record import TrialResult, write_trial
from .trials_db import TrialsDB

CLOCK_PINGS = 7
# The start pose is the mean over the last START_POSE_S of robotd's rest (REST_S, 0.5 s), not all of it: in the
# rest's first 0.1-0.2 s the body still settles from the ramp in (gecko7 and spider9 turn 0.3-0.5 deg more,
# babyA 1.7 deg over the whole rest), and a frame is stamped on arrival, 55-70 ms after the scene it shows
# in the lab (render, JPEG, stream, decode), so the rest's first frames show the ramp's end.
START_POSE_S = 0.25


class Phase(enum.Enum):
    REST = "rest"  # in view, limp, before the start command
    TRIAL = "trial"  # from the start command on: the robot may be running, even if the reply to `start` is lost
    ENDING = "ending"  # the duration is over; the robot ramps out, until it reports its trial over
    ENDED = "ended"  # the robot is back at neutral, relaxed; the tail is captured

    @property
    def moving(self) -> bool:
        return self in (Phase.TRIAL, Phase.ENDING)


class TrialInterrupted(KeyboardInterrupt):
    """Ctrl-C during a trial; the message says what became of the robot and what was kept."""


@dataclass(frozen=True)
class TrialPlan:
    direction_deg: float
    duration_s: float = 60.0
    rest_s: float = 3.0  # in view, limp, before the start command: the camera's solve (the start pose is robotd's rest)
    tail_s: float = 1.0  # captured after the trial's end
    controller: str | None = None  # the stored controller to run, by name; None: the one held for the direction
    closed_loop: bool = False  # steer toward the direction from the start pose (`camera_loop`)


def held_controller(link: Link, direction_deg: float, name: str | None = None) -> tuple[str, StoredController]:
    """The controller the robot holds for a direction (or under `name`, for that direction), or a refusal naming
    what it does hold."""
    held = link.send(List()).controllers
    if name is not None:
        if name not in held or abs(held[name].direction_deg - direction_deg) > 1e-9:
            what = f"is for {held[name].direction_deg:g} deg" if name in held else "is not stored"
            raise TrialError(f"{link.name}: controller {name!r} {what}, not for direction {direction_deg:g} deg")
        return name, held[name]
    matches = for_direction(held, direction_deg)
    if len(matches) > 1:
        raise TrialError(
            f"{link.name} holds {len(matches)} controllers for direction {direction_deg:g} deg "
            f"({', '.join(matches)}): delete all but one (robotctl delete ROBOT NAME)"
        )
    if matches:
        return matches[0], held[matches[0]]
    holds = ", ".join(f"{n} ({i.direction_deg:g} deg)" for n, i in held.items()) or "none"
    raise TrialError(
        f"{link.name} holds no controller for direction {direction_deg:g} deg (it holds: {holds}); "
        f"upload one with `robotctl upload`"
    )


def clock_offset(link: Link) -> tuple[float, float]:
    """(robot clock - host clock, its uncertainty) in seconds, from the quickest of a few round trips."""
    best = None
    for _ in range(CLOCK_PINGS):
        sent = time.time()
        robot_time = link.send(GetStatus()).time
        received = time.time()
        if best is None or received - sent < best[1]:
            best = (robot_time - (sent + received) / 2, received - sent)
    return best[0], best[1] / 2


def simulated(link: Link, name: str, held: StoredController, body: Body, plan: TrialPlan) -> dict:
    """What the simulator gives the controller for this trial's direction and duration: the learning run's own
    figure when it evaluated as long, else a simulation of the controller the robot holds (fetched with `get`).
    A fitness of another duration is not comparable: a 20-s trial goes a third of a 60-s one's way."""
    if held.sim_fitness is not None and held.sim_duration_s == plan.duration_s:
        return {"sim_fitness": held.sim_fitness, "sim_duration_s": plan.duration_s, "sim_by": "the learning run"}
    from ...sim.simulator import SimConfig, evaluate

    try:
        text = link.send(Get(name)).controller
    except RobotRefused as exc:  # a robotd from before `get`
        return {"sim_fitness": None, "sim_duration_s": None, "sim_by": f"not comparable: {exc.error}"}
    controller = parse_controller(text, f"{link.name}:{name}")
    result = evaluate(
        body,
        controller,
        plan.direction_deg,
        plan.duration_s,
        config=SimConfig(modules=controller.provenance.get("modules")),
    )
    return {
        "sim_fitness": result.score.fitness,
        "sim_duration_s": plan.duration_s,
        "sim_by": "simulated for this trial",
    }


class Lifecycle:
    """The trial on the robot: the controller it runs (`name`), its phase, and when each phase began on the
    host's clock. The frames move it on (`step`); a fault reads `phase` to tell what became of the robot."""

    def __init__(self, link: Link, plan: TrialPlan, name: str, controller: StoredController) -> None:
        self.link, self.plan, self.name, self.controller = link, plan, name, controller
        self.heartbeat = Heartbeat(link)
        self.phase = Phase.REST
        self.first: float | None = None  # the first frame's stamp: the rest is timed from it
        self.started_at = 0.0  # host time of the start command
        self.polled_at = 0.0  # of the last look at whether the robot still runs
        self.ended_at: float | None = None  # stamp of the frame on which the robot was seen to have ended

    def step(self, stamp: float, now: float) -> float:
        """The phase after the frame stamped `stamp` (host time `now`): the rest over, the robot is started;
        the duration over, it is asked, at most once a heartbeat period, whether it still runs. The host time after."""
        if self.first is None:
            self.first = stamp
        if self.phase is Phase.REST and stamp - self.first >= self.plan.rest_s:
            if caught_up(stamp, now, stamp - self.first - self.plan.rest_s):
                return self._start()
        if self.phase.moving and now - self.started_at >= self.plan.duration_s:
            self.phase = Phase.ENDING
            if now - self.polled_at >= HEARTBEAT_S:
                self.polled_at = now
                if not self.link.send(GetStatus()).running:
                    self.phase, self.ended_at = Phase.ENDED, stamp
        return now

    def _start(self) -> float:
        self.phase = Phase.TRIAL  # before the command: the robot may run even if its reply is lost
        self.link.send(Start(name=self.name, duration=self.plan.duration_s, heartbeat=True))
        self.heartbeat.start()  # the start command was the first
        self.started_at = time.time()
        return self.started_at

    def seconds(self, stamp: float, now: float) -> float:
        """For the progress: seconds into the rest, into the trial (up to its duration), or since its duration ended."""
        if self.phase is Phase.REST:
            assert self.first is not None  # `step` has seen a frame
            return stamp - self.first
        if self.phase is Phase.TRIAL:
            return min(now - self.started_at, self.plan.duration_s)
        return now - self.started_at - self.plan.duration_s

    def tail_captured(self, stamp: float) -> bool:
        return self.ended_at is not None and stamp - self.ended_at >= self.plan.tail_s


class _Video:
    """The trial's video, recorded to a hidden temporary file: `write_trial` moves it into the trial's folder,
    and a refused trial's is removed (`discard`)."""

    def __init__(self, path: Path, source: FrameSource) -> None:
        self.path, self.source = path, source
        self.writer: cv2.VideoWriter | None = None

    def write(self, frame: np.ndarray) -> None:
        if self.writer is None:  # a live camera's fps is measured on its first frames before the first is yielded
            size = (frame.shape[1], frame.shape[0])
            self.writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.source.fps, size)
        self.writer.write(frame)

    def release(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.writer = None

    def discard(self) -> None:
        self.release()
        self.path.unlink(missing_ok=True)


def run_trial(
    link: Link,
    entry: RobotEntry,
    source: FrameSource,
    arena: Arena,
    plan: TrialPlan,
    folder: Path,
    db: TrialsDB,
    progress: Callable[[str, float, Fix | None], None] | None = None,
    check: Callable[[TrialLog], None] | None = None,
) -> TrialResult:
    """One trial, written to `folder` and `db` once scored. `progress(phase, seconds, fix)` per frame: seconds into
    the rest, into the trial (up to its duration), or since its duration ended. `check(log)`, if given, runs once the
    robot has ended its trial, with its log, before anything is written: it raises TrialError for a trial that cannot
    be trusted."""
    trial = Lifecycle(link, plan, *held_controller(link, plan.direction_deg, plan.controller))
    if plan.closed_loop and not trial.controller.steerable:
        raise TrialError(
            f"{link.name}: controller {trial.name!r} has no steering gains, so a closed loop cannot steer it: learn "
            "them with `robotctl steering learn` and upload the file it writes"
        )
    loop = CameraLoop(link, toward(plan.direction_deg)) if plan.closed_loop else None
    clock = clock_offset(link)
    track = TrialTrack(arena.with_robot_id(entry.marker_id))
    folder.parent.mkdir(parents=True, exist_ok=True)
    video = _Video(folder.parent / f".{folder.name}.video.mp4", source)
    try:
        with raised_priority() if loop is not None else contextlib.nullcontext({}) as priority:  # frames to signals
            _capture(source, trial, track, video, progress, loop)
        trial.heartbeat.stop()
        video.release()
        log = _ended_log(link, trial.heartbeat.longest_gap)
        if check is not None:
            check(log)
        _align(track, log, clock[0])
        info = _info(trial, entry, db, track, log, clock, source)
        if loop is not None:
            info["closed_loop"] = {**loop.summary(), "priority": priority}
        result = _scored(track, plan, info)
        write_trial(folder, result, track, video.path, db, loop.sent if loop else None)  # both or neither
        return result
    except LinkError as exc:  # the link dropped or robotd died: nothing can be sent; robotd looks after itself
        raise TrialError(f"trial refused: {_link_lost(entry.name, trial.phase, exc)}") from None
    except CaptureError as exc:
        stopped = _stop_quietly(link) if trial.phase.moving else ""
        raise TrialError(f"trial refused: {exc}{stopped}; {NOTHING_WRITTEN}") from None
    except KeyboardInterrupt:
        trial.heartbeat.stop()
        stopped = NOT_MOVING.get(trial.phase) or _stop_quietly(link)
        raise TrialInterrupted(f"trial interrupted{stopped}; {NOTHING_WRITTEN}") from None
    except BaseException:
        if trial.phase.moving:
            _stop_quietly(link)
        raise
    finally:
        trial.heartbeat.stop()
        video.discard()


def _capture(
    source: FrameSource,
    trial: Lifecycle,
    track: TrialTrack,
    video: _Video,
    progress: Callable[[str, float, Fix | None], None] | None,
    loop: CameraLoop | None = None,
) -> None:
    """Every frame into the video and the track, each moving the trial on (and, closed loop, steering the robot),
    until the tail after its end is captured."""
    for stamp, frame in source.frames():
        trial.heartbeat.check()
        video.write(frame)
        fix = track.add(stamp, frame)
        now = trial.step(stamp, time.time())
        if loop is not None and trial.phase is Phase.TRIAL:
            loop.frame(fix, now)
        if progress:
            progress(trial.phase.value, trial.seconds(stamp, now), fix)
        if trial.tail_captured(stamp):
            return
    raise TrialError(f"{source.name}: the frames ended before the trial did")


def _ended_log(link: Link, longest_gap: float) -> TrialLog:
    """The robot's log of the trial, which it must have ended itself: one stopped early is not scored."""
    log = link.send(Log(arrays=False)).log
    if log.stopped_by != "end":
        why = f"; {_no_heartbeat(longest_gap)}" if log.stopped_by == "heartbeat" else ""
        raise TrialError(f"{link.name} stopped the trial early (stopped by: {log.stopped_by}){why}; it is not scored")
    return log


def _align(track: TrialTrack, log: TrialLog, offset: float) -> None:
    """The track's start (tick 0) and start pose taken from the robot's log, on the host's clock."""
    track.finish()
    track.t0 = track.rest_until = log.start_wall - offset
    # the end of robotd's rest after its ramp in: the start pose
    track.rest_from = max(log.rest_wall - offset, track.t0 - START_POSE_S)


def _info(
    trial: Lifecycle,
    entry: RobotEntry,
    db: TrialsDB,
    track: TrialTrack,
    log: TrialLog,
    clock: tuple[float, float],
    source: FrameSource,
) -> dict:
    """What the trial record says of how the trial was run, beside its scores."""
    name, controller, plan = trial.name, trial.controller, trial.plan
    return {
        "robot": entry.name,
        "body": entry.body.name,
        "repetition": db.next_repetition(entry.name, controller.weights_sha256, plan.direction_deg),
        "controller": {"name": name, **dump(controller), **simulated(trial.link, name, controller, entry.body, plan)},
        "started_at": track.t0,
        "stopped_by": log.stopped_by,
        "overruns": log.overruns,
        "clock": {"offset_s": clock[0], "uncertainty_s": clock[1]},
        "camera_source": source.name,
        "camera_fps": source.fps,
        "heartbeat": {"period_s": HEARTBEAT_S, "longest_gap_s": round(trial.heartbeat.longest_gap, 4)},
    }


def _scored(track: TrialTrack, plan: TrialPlan, info: dict) -> TrialResult:
    try:
        return TrialResult.from_track(track, plan.direction_deg, plan.duration_s, info)
    except TrackingError as exc:
        raise TrialError(f"the trial cannot be scored: {exc}") from None


NOTHING_WRITTEN = "no trial folder or database row was written"
NOT_MOVING = {Phase.REST: "; the robot had not been started", Phase.ENDED: "; the robot had ended its trial"}
WATCHDOG = "link.heartbeat_s (robotd.toml; 1 s by default)"  # robotd's window without a heartbeat


def _no_heartbeat(longest_gap: float) -> str:
    return (
        f"its watchdog heard no heartbeat for {WATCHDOG}, and this host's were "
        f"at most {longest_gap:.2f} s apart (one is sent every {HEARTBEAT_S:g} s): longer than the window, this host "
        f"was too busy to send them; shorter, the link or robotd delayed them"
    )


def _link_lost(robot: str, phase: Phase, exc: LinkError) -> str:
    what = "does not answer" if isinstance(exc, NoReply) else "lost the link"
    if phase is Phase.REST:
        return f"robot {robot} {what} before the start ({exc}); the robot was not started; {NOTHING_WRITTEN}"
    if phase is Phase.ENDED:
        return (
            f"robot {robot} {what} after its trial ended ({exc}): its log could not be read; {NOTHING_WRITTEN}. "
            "Its servos are relaxed"
        )
    return (
        f"robot {robot} {what} mid-trial ({exc}); {NOTHING_WRITTEN}. If robotd still runs, it stops the trial by "
        f"its heartbeat watchdog once no heartbeat has come for {WATCHDOG}, ramps the servos to neutral and "
        "relaxes them; if robotd was killed, its servos are limp already (no process drives them)"
    )


def _stop_quietly(link: Link) -> str:
    """Stops the robot's trial (ramp to neutral, then relaxed); what became of it, for a refusal's message."""
    try:
        link.send(Stop())
        return f"; {link.name} was stopped: its servos ramp to neutral and relax"
    except (OSError, RobotRefused) as exc:
        return f"; stopping {link.name} failed ({exc}): its heartbeat watchdog stops it and relaxes the servos"
