"""Real time for robotd's trials: what Linux offers, used when it is permitted, quietly done without when not.

Each is tried on its own, as the `[realtime]` table of robotd.toml asks (`RealtimeConfig`):

- **SCHED_FIFO** at `priority` (1-99; 0 = off) for the trial thread alone: the trial thread calls
  `apply_to_current_thread()` when it starts (Linux schedules threads one by one: `sched_setscheduler(0, ...)`
  from inside a thread sets that thread). The link threads stay on the normal scheduler, so a trial that
  overruns cannot starve the link that would stop it. `apply()` tries it once, on a short-lived thread, to
  know whether it is permitted before any trial.
- **CPU affinity**: the trial thread on `cpu` (unset = any); `apply()` keeps the calling thread - and so
  every thread robotd starts after it (a thread inherits its creator's cpus) - on the other cpus.
- **mlockall(MCL_CURRENT | MCL_FUTURE)**: no page of robotd is swapped out or read back from disk mid-trial
  (`lock_memory`). Only tried when nothing can fail later: with CAP_IPC_LOCK or an unlimited
  RLIMIT_MEMLOCK (a limit large enough today would turn a later allocation into a MemoryError).
- **No garbage collection during a trial** (`pause_gc`): `trial_gc()` collects, freezes what exists and
  disables the collector; after the trial it is unfrozen and enabled again.

What is not permitted (no CAP_SYS_NICE or RLIMIT_RTPRIO, no such cpu, no CAP_IPC_LOCK) is one entry of the
report's `fallbacks` and one INFO log line; nothing raises. `deploy/robotd.service` permits all of it.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import gc
import logging
import os
import resource
import sys
import threading
from collections.abc import Iterator

from ..core.schema import rule, schema

log = logging.getLogger("robotd")

MAX_PRIORITY = 99  # SCHED_FIFO's range on Linux is 1-99
MCL_CURRENT, MCL_FUTURE = 1, 2  # <sys/mman.h> on Linux (x86, ARM)
CAP_IPC_LOCK = 14


@schema
class RealtimeConfig:
    """robotd.toml's `[realtime]` table."""

    priority: int = rule(
        f"a SCHED_FIFO priority within 0 (off) .. {MAX_PRIORITY}", lambda v: 0 <= v <= MAX_PRIORITY, default=50
    )  # the trial thread's
    cpu: int | None = rule(
        "a cpu number (0, 1, ...)", lambda v: v >= 0, default=None
    )  # the trial thread's cpu; None = any
    lock_memory: bool = True  # mlockall
    pause_gc: bool = True  # no garbage collection during a trial


_applied: RealtimeConfig | None = None  # what apply() was given; None: apply() has not run (tests, tools)
_process_cpus: set[int] | None = None  # the cpus robotd was given, before apply() kept its threads off `cpu`


def _error_name(exc: OSError) -> str:
    return errno.errorcode.get(exc.errno, str(exc.errno)) if exc.errno else type(exc).__name__


def _set_thread(settings: RealtimeConfig, cpus: set[int]) -> tuple[int | bool, list[int] | None, list[str]]:
    """SCHED_FIFO and the cpu for the calling thread: (priority or False, [cpu] or None, fallbacks)."""
    fifo: int | bool = False
    pinned: list[int] | None = None
    fallbacks = []
    if settings.priority:
        if not hasattr(os, "sched_setscheduler"):
            fallbacks.append("sched_fifo: not supported on this system")
        else:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.priority))
                fifo = settings.priority
            except PermissionError as exc:
                fallbacks.append(
                    f"sched_fifo: not permitted ({_error_name(exc)}): needs CAP_SYS_NICE or "
                    f"RLIMIT_RTPRIO >= {settings.priority} (LimitRTPRIO= in the systemd unit)"
                )
            except OSError as exc:
                fallbacks.append(f"sched_fifo: refused ({_error_name(exc)}: {exc.strerror or exc})")
    if settings.cpu is not None:
        if not hasattr(os, "sched_setaffinity"):
            fallbacks.append("affinity: not supported on this system")
        elif settings.cpu not in cpus:
            fallbacks.append(
                f"affinity: cpu {settings.cpu} is not one of this process's cpus ({', '.join(map(str, sorted(cpus)))})"
            )
        else:
            try:
                os.sched_setaffinity(0, {settings.cpu})
                pinned = [settings.cpu]
            except OSError as exc:
                fallbacks.append(f"affinity: refused ({_error_name(exc)}: {exc.strerror or exc})")
    return fifo, pinned, fallbacks


def _cpus() -> set[int]:
    global _process_cpus
    if _process_cpus is None:
        _process_cpus = (
            set(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else set(range(os.cpu_count() or 1))
        )
    return _process_cpus


def _may_lock_memory() -> str | None:
    """Why mlockall must not be tried, or None: it needs CAP_IPC_LOCK or an unlimited RLIMIT_MEMLOCK."""
    if not sys.platform.startswith("linux"):
        return "not supported on this system"
    soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if soft == resource.RLIM_INFINITY:
        return None
    try:
        with open("/proc/self/status") as status:
            effective = next((int(line.split()[1], 16) for line in status if line.startswith("CapEff:")), 0)
    except OSError:
        effective = 0
    if effective >> CAP_IPC_LOCK & 1:
        return None
    return (
        f"not permitted: RLIMIT_MEMLOCK is {soft // 1024} KiB and no CAP_IPC_LOCK "
        f"(LimitMEMLOCK=infinity in the systemd unit)"
    )


def _mlockall() -> int:
    """mlockall(MCL_CURRENT | MCL_FUTURE) through libc: 0, or the errno."""
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    return 0 if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0 else ctypes.get_errno()


def apply(settings: RealtimeConfig = RealtimeConfig(), log_now: bool = True) -> dict:
    """Set up what the process needs (memory locked; this thread and the threads it starts later off the
    trial's cpu), find out whether the trial thread may have SCHED_FIFO and its cpu, and remember `settings`
    for `apply_to_current_thread` and `trial_gc`. Call it once, before starting other threads. The report:

        {"sched_fifo": priority or False, "affinity": [cpu] or None, "other_threads": [cpus] or None,
         "mlockall": bool, "gc": "frozen" (during trials) or "normal", "fallbacks": ["sched_fifo: ...", ...]}

    Never raises for what the system does not permit; `log_now=False` leaves the log lines to a later
    `announce(report)` (robotd logs them once its links are open)."""
    global _applied
    _applied = settings
    cpus = _cpus()
    probe: list = []
    thread = threading.Thread(target=lambda: probe.append(_set_thread(settings, cpus)), name="realtime-probe")
    thread.start()
    thread.join()
    fifo, pinned, fallbacks = probe[0]
    others = None
    if pinned and len(cpus) > 1:
        try:
            os.sched_setaffinity(0, cpus - set(pinned))
            others = sorted(cpus - set(pinned))
        except OSError as exc:
            fallbacks.append(f"affinity: other threads not moved off cpu {pinned[0]} ({_error_name(exc)})")
    locked = False
    if settings.lock_memory:
        reason = _may_lock_memory()
        if reason is None:
            code = _mlockall()
            locked = code == 0
            if code:
                reason = f"failed ({errno.errorcode.get(code, code)}: {os.strerror(code)})"
        if reason is not None:
            fallbacks.append(f"mlockall: {reason}")
    report = {
        "sched_fifo": fifo,
        "affinity": pinned,
        "other_threads": others,
        "mlockall": locked,
        "gc": "frozen" if settings.pause_gc else "normal",
        "fallbacks": fallbacks,
    }
    if log_now:
        announce(report)
    return report


def announce(report: dict) -> None:
    """One INFO line per fallback, and one for what is in effect."""
    for fallback in report["fallbacks"]:
        log.info("real time: %s", fallback)
    fifo = f"SCHED_FIFO {report['sched_fifo']}" if report["sched_fifo"] else "normal scheduling"
    cpu = f"cpu {report['affinity'][0]}" if report["affinity"] else "any cpu"
    log.info(
        "real time: trials at %s on %s; memory %s; gc %s during trials",
        fifo,
        cpu,
        "locked" if report["mlockall"] else "not locked",
        "off" if report["gc"] == "frozen" else "on",
    )


def apply_to_current_thread(settings: RealtimeConfig | None = None) -> dict:
    """SCHED_FIFO and the cpu for the calling thread (the trial thread calls it first thing) as `settings`
    say - by default those `apply()` was given; before `apply()` (tests, tools) nothing is changed. They last
    as long as the thread. Returns {"sched_fifo": priority or False, "affinity": [cpu] or None,
    "fallbacks": [...]}; never raises (the fallbacks were logged by `apply()`; here they are debug lines)."""
    settings = _applied if settings is None else settings
    if settings is None:
        return {"sched_fifo": False, "affinity": None, "fallbacks": []}
    fifo, pinned, fallbacks = _set_thread(settings, _cpus())
    for fallback in fallbacks:
        log.debug("real time, trial thread: %s", fallback)
    return {"sched_fifo": fifo, "affinity": pinned, "fallbacks": fallbacks}


@contextlib.contextmanager
def trial_gc(pause: bool | None = None) -> Iterator[None]:
    """No garbage collection inside: collect, `gc.freeze()` what exists, `gc.disable()`; on the way out -
    an exception too - unfreeze and enable the collector again (if it was enabled). `pause` defaults to the
    `pause_gc` that `apply()` was given (True before `apply()`); False makes this do nothing."""
    if pause is None:
        pause = _applied.pause_gc if _applied is not None else True
    if not pause:
        yield
        return
    was_enabled = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if was_enabled:
            gc.enable()
