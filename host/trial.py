"""A real trial: the robot rests in the camera's view, walks its controller for a direction, is tracked
live, and is scored with the same fitness as in simulation.

Clocks: frames are stamped on the host's clock, the robot logs tick 0 (`start_wall`) on its own. Before the
start the host asks the robot's time a few times and keeps the reply with the shortest round trip: the
offset between the clocks is known to half that round trip, which the summary reports. The trial is started
with a heartbeat, so a host that dies mid-trial stops the robot; any failure on the host stops it too.

Faults: a camera that stalls (no frame for capture.STALL_S) refuses the trial and stops the robot; a link that
drops or a robotd that dies refuses it without another word to the robot (robotd's heartbeat watchdog
stops its trial and relaxes the servos; a killed robotd drives nothing). A refused trial writes nothing: the
video is recorded to a hidden temporary file that is removed, and the folder and its database row are written
together by `write_trial` once the trial is scored.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2

from ..core.errors import CaptureError, LinkError, NoReply, TrialError
from .arena import Arena
from .capture import FrameSource
from .link import Link, RobotRefused
from .registry import RobotEntry
from .track import TrialTrack
from .tracker import Fix, TrackingError
from .trial_record import TrialResult, write_trial
from .trials_db import TrialsDB
from .upload import for_direction

HEARTBEAT_S = 0.25
CLOCK_PINGS = 7


@dataclass(frozen=True)
class TrialPlan:
    direction_deg: float
    duration_s: float = 60.0
    rest_s: float = 3.0  # in view, limp, before the start command: the camera's solve (the start pose is robotd's rest)
    tail_s: float = 1.0  # captured after the trial's end


def held_controller(link: Link, direction_deg: float) -> tuple[str, dict]:
    """The controller the robot holds for a direction, or a refusal naming what it does hold."""
    held = link.call("list")["controllers"]
    matches = for_direction(held, direction_deg)
    if len(matches) > 1:
        raise TrialError(f"{link.name} holds {len(matches)} controllers for direction {direction_deg:g} deg "
                         f"({', '.join(matches)}): delete all but one (robotctl delete ROBOT NAME)")
    if matches:
        return matches[0], held[matches[0]]
    holds = ", ".join(f"{n} ({i['direction_deg']:g} deg)" for n, i in held.items()) or "none"
    raise TrialError(f"{link.name} holds no controller for direction {direction_deg:g} deg (it holds: {holds}); "
                     f"upload one with `robotctl upload`")


def clock_offset(link: Link) -> tuple[float, float]:
    """(robot clock - host clock, its uncertainty) in seconds, from the quickest of a few round trips."""
    best = None
    for _ in range(CLOCK_PINGS):
        sent = time.time()
        robot_time = link.call("status")["time"]
        received = time.time()
        if best is None or received - sent < best[1]:
            best = (robot_time - (sent + received) / 2, received - sent)
    return best[0], best[1] / 2


def run_trial(link: Link, entry: RobotEntry, source: FrameSource, arena: Arena, plan: TrialPlan, folder: Path, db: TrialsDB,
              progress: Callable[[str, float, Fix | None], None] | None = None) -> TrialResult:
    name, controller = held_controller(link, plan.direction_deg)
    offset, offset_uncertainty = clock_offset(link)
    track = TrialTrack(arena.with_robot_id(entry.marker_id))
    folder.parent.mkdir(parents=True, exist_ok=True)
    video_path = folder.parent / f".{folder.name}.video.mp4"
    writer = None
    phase = "rest"  # then "trial" once `start` is sent, "ended" once the robot reports it over
    started_at = last_beat = 0.0  # host time of the start command, of the last heartbeat sent
    longest_gap = 0.0  # between two heartbeats sent (the start command counts as one): says which side was late

    def beat() -> None:
        """A heartbeat, if one is due: per frame, and while the camera is late (the source calls it)."""
        nonlocal last_beat, longest_gap
        if phase == "trial" and time.time() - last_beat >= HEARTBEAT_S:
            sent = time.time()
            longest_gap = max(longest_gap, sent - last_beat)
            link.call("heartbeat")
            last_beat = sent

    try:
        first = ended_at = None
        for stamp, frame in source.frames(idle=beat):
            if writer is None:  # a live camera's fps is measured on its first frames before the first is yielded
                writer = cv2.VideoWriter(str(video_path), cv2.VideoWriter_fourcc(*"mp4v"), source.fps, (frame.shape[1], frame.shape[0]))
                first = stamp
            writer.write(frame)
            fix = track.add(stamp, frame)
            if phase == "rest" and stamp - first >= plan.rest_s:
                phase = "trial"  # from here on the robot may be running, even if the reply to `start` is lost
                last_beat = time.time()
                link.call("start", retry=False, name=name, duration=plan.duration_s, heartbeat=True)
                started_at = time.time()
            elif phase == "trial" and time.time() - last_beat >= HEARTBEAT_S:
                beat()
                if time.time() - started_at >= plan.duration_s and not link.call("status")["running"]:
                    phase, ended_at = "ended", stamp  # the robot is back at neutral, relaxed
            if progress:
                progress(*(("rest", stamp - first) if phase == "rest" else ("trial", stamp - started_at)), fix)
            if ended_at is not None and stamp - ended_at >= plan.tail_s:
                break
        else:
            raise TrialError(f"{source.name}: the frames ended before the trial did")
        writer.release()
        writer = None
        log = link.call("log", arrays=False)["log"]
        if log["stopped_by"] != "end":
            why = f"; {_no_heartbeat(longest_gap)}" if log["stopped_by"] == "heartbeat" else ""
            raise TrialError(f"{link.name} stopped the trial early (stopped by: {log['stopped_by']}){why}; it is not scored")
        track.finish()
        track.t0 = track.rest_until = log["start_wall"] - offset
        track.rest_from = log["rest_wall"] - offset  # robotd's rest after its ramp in: the start pose
        info = {
            "robot": entry.name, "body": entry.body.name, "repetition": db.next_repetition(entry.name, controller["weights_sha256"], plan.direction_deg),
            "controller": {"name": name, **controller}, "started_at": track.t0, "stopped_by": log["stopped_by"],
            "clock": {"offset_s": offset, "uncertainty_s": offset_uncertainty}, "camera_source": source.name,
            "camera_fps": source.fps,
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
        stopped = _stop_quietly(link) if phase == "trial" else ""
        raise TrialError(f"trial refused: {exc}{stopped}; {NOTHING_WRITTEN}") from None
    except BaseException:
        if phase == "trial":
            _stop_quietly(link)
        raise
    finally:
        if writer is not None:
            writer.release()
        video_path.unlink(missing_ok=True)


NOTHING_WRITTEN = "no trial folder or database row was written"
WATCHDOG = "link.heartbeat_s (robotd.toml; 1 s by default)"  # robotd's window without a heartbeat


def _no_heartbeat(longest_gap: float) -> str:
    return (f"its watchdog heard no heartbeat for {WATCHDOG}, and this host's were "
            f"at most {longest_gap:.2f} s apart (one is sent every {HEARTBEAT_S:g} s): longer than the window, this host "
            f"was too busy to send them; shorter, the link or robotd delayed them")


def _link_lost(robot: str, phase: str, exc: LinkError) -> str:
    what = "does not answer" if isinstance(exc, NoReply) else "lost the link"
    if phase == "rest":
        return f"robot {robot} {what} before the start ({exc}); the robot was not started; {NOTHING_WRITTEN}"
    if phase == "ended":
        return f"robot {robot} {what} after its trial ended ({exc}): its log could not be read; {NOTHING_WRITTEN}. Its servos are relaxed"
    return (f"robot {robot} {what} mid-trial ({exc}); {NOTHING_WRITTEN}. If robotd still runs, it stops the trial by its heartbeat "
            f"watchdog once no heartbeat has come for {WATCHDOG}, ramps the servos to neutral "
            f"and relaxes them; if robotd was killed, its servos are limp already (no process drives them)")


def _stop_quietly(link: Link) -> str:
    """Stops the robot's trial (ramp to neutral, then relaxed); what became of it, for a refusal's message."""
    try:
        link.call("stop")
        return f"; {link.name} was stopped: its servos ramp to neutral and relax"
    except (OSError, RobotRefused) as exc:
        return f"; stopping {link.name} failed ({exc}): its heartbeat watchdog stops it and relaxes the servos"
