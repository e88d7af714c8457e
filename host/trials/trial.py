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

import enum
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2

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
from ..robots.heartbeat import HEARTBEAT_S, Heartbeat
from ..robots.link import Link, RobotRefused
from ..robots.registry import RobotEntry
from ..robots.upload import for_direction
from ..tracking.track import TrialTrack
from ..tracking.tracker import Fix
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
    name, controller = held_controller(link, plan.direction_deg, plan.controller)
    offset, offset_uncertainty = clock_offset(link)
    track = TrialTrack(arena.with_robot_id(entry.marker_id))
    folder.parent.mkdir(parents=True, exist_ok=True)
    video_path = folder.parent / f".{folder.name}.video.mp4"
    writer = None
    heartbeat = Heartbeat(link)
    phase = Phase.REST
    started_at = polled_at = 0.0  # host time of the start command, of the last look at whether the robot still runs

    try:
        first = ended_at = None
        for stamp, frame in source.frames():
            heartbeat.check()
            if writer is None:  # a live camera's fps is measured on its first frames before the first is yielded
                writer = cv2.VideoWriter(
                    str(video_path), cv2.VideoWriter_fourcc(*"mp4v"), source.fps, (frame.shape[1], frame.shape[0])
                )
                first = stamp
            writer.write(frame)
            fix = track.add(stamp, frame)
            now = time.time()
            if phase is Phase.REST and stamp - first >= plan.rest_s:
                phase = Phase.TRIAL
                link.send(Start(name=name, duration=plan.duration_s, heartbeat=True))
                heartbeat.start()  # the start command was the first
                started_at = now = time.time()
            elif phase.moving and now - started_at >= plan.duration_s:
                phase = Phase.ENDING
                if now - polled_at >= HEARTBEAT_S:
                    polled_at = now
                    if not link.send(GetStatus()).running:
                        phase, ended_at = Phase.ENDED, stamp
            if progress:
                if phase is Phase.REST:
                    seconds = stamp - first
                elif phase is Phase.TRIAL:
                    seconds = min(now - started_at, plan.duration_s)
                else:
                    seconds = now - started_at - plan.duration_s
                progress(phase.value, seconds, fix)
            if ended_at is not None and stamp - ended_at >= plan.tail_s:
                break
        else:
            raise TrialError(f"{source.name}: the frames ended before the trial did")
        heartbeat.stop()
        writer.release()
        writer = None
        log = link.send(Log(arrays=False)).log
        if log.stopped_by != "end":
            why = f"; {_no_heartbeat(heartbeat.longest_gap)}" if log.stopped_by == "heartbeat" else ""
            raise TrialError(
                f"{link.name} stopped the trial early (stopped by: {log.stopped_by}){why}; it is not scored"
            )
        if check is not None:
            check(log)
        track.finish()
        track.t0 = track.rest_until = log.start_wall - offset
        # the end of robotd's rest after its ramp in: the start pose
        track.rest_from = max(log.rest_wall - offset, track.t0 - START_POSE_S)
        info = {
            "robot": entry.name,
            "body": entry.body.name,
            "repetition": db.next_repetition(entry.name, controller.weights_sha256, plan.direction_deg),
            "controller": {"name": name, **dump(controller), **simulated(link, name, controller, entry.body, plan)},
            "started_at": track.t0,
            "stopped_by": log.stopped_by,
            "overruns": log.overruns,
            "clock": {"offset_s": offset, "uncertainty_s": offset_uncertainty},
            "camera_source": source.name,
            "camera_fps": source.fps,
            "heartbeat": {"period_s": HEARTBEAT_S, "longest_gap_s": round(heartbeat.longest_gap, 4)},
        }
        try:
            result = TrialResult.from_track(track, plan.direction_deg, plan.duration_s, info)
        except TrackingError as exc:
            raise TrialError(f"the trial cannot be scored: {exc}") from None
        write_trial(folder, result, track, video_path, db)  # the folder and its row, both or neither
        return result
    except LinkError as exc:  # the link dropped or robotd died: nothing can be sent; robotd looks after itself
        raise TrialError(f"trial refused: {_link_lost(entry.name, phase, exc)}") from None
    except CaptureError as exc:
        stopped = _stop_quietly(link) if phase.moving else ""
        raise TrialError(f"trial refused: {exc}{stopped}; {NOTHING_WRITTEN}") from None
    except KeyboardInterrupt:
        heartbeat.stop()
        stopped = {Phase.REST: "; the robot had not been started", Phase.ENDED: "; the robot had ended its trial"}
        raise TrialInterrupted(
            f"trial interrupted{stopped.get(phase) or _stop_quietly(link)}; {NOTHING_WRITTEN}"
        ) from None
    except BaseException:
        if phase.moving:
            _stop_quietly(link)
        raise
    finally:
        heartbeat.stop()
        if writer is not None:
            writer.release()
        video_path.unlink(missing_ok=True)


NOTHING_WRITTEN = "no trial folder or database row was written"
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
