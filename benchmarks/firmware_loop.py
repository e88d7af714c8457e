r"""The control loop at 50 Hz for 16 hinges on the fake PCA9685 driver, without and with a busy loop on every
other core: each tick's lateness against its own deadline (p50, p99, max, ticks over 2 ms), CPU time per tick,
overruns and I2C bytes per tick. The loop runs on a thread of its own, as in robotd, with real time as robotd applies
it (`firmware.realtime`: SCHED_FIFO, the loop pinned to one cpu, memory locked, no gc during the trial) where this
machine permits it; `--realtime both` also runs every condition without it, first.

    python benchmarks/firmware_loop.py [--duration 60] [--repeat 1] [--realtime on|off|both] [--cpu N] \
        [--priority 50] [--json]

Lateness: tick k is due at t0 + k/rate. A tick the loop waited for is late by (when its work began) - (the
deadline it waited for, recorded by a clock wrapped around the loop's); a tick that found deadlines already
passed runs at once as the latest of them (the loop's rule: k = floor(elapsed * rate)) and is late against
that one, its missed deadlines counted as overruns. Nothing is rounded to the nearest slot. With
`--repeat N` the conditions alternate N times and each figure is the median over the repeats; `ratio` is
load / no load.
"""

from __future__ import annotations

import argparse
import functools
import json
import multiprocessing
import os
import threading
import time

import numpy as np

from robotctl.core.body import load_body
from robotctl.core.cpg import Cpg
from robotctl.core.modules import load_module_set
from robotctl.core.pulses import PulseMap, ServoCalibration, ServoMapping
from robotctl.core.topology import topology
from robotctl.firmware import realtime
from robotctl.firmware.loop import ControlLoop, TrialLog, WallClock
from robotctl.firmware.servos.fake_pca9685 import FakeI2C, FakePCA9685
from robotctl.firmware.servos.pca9685 import Pca9685Servos

RATE_HZ = 50.0
FIGURES = (
    "late_ms_p50",
    "late_ms_p99",
    "late_ms_max",
    "late_ms_over_2",
    "cpu_ms_median",
    "cpu_ms_p99",
    "overruns",
    "overrun_ticks",
)


class RecordingClock:
    """The wall clock, recording each deadline waited for and when the wait returned."""

    def __init__(self) -> None:
        self.waits: list[tuple[float, float]] = []

    @staticmethod
    def now() -> float:
        return WallClock.now()

    def sleep_until(self, deadline: float, stop: threading.Event) -> None:
        WallClock.sleep_until(deadline, stop)
        self.waits.append((deadline, time.monotonic()))


def busy(cpu: int | None, ready) -> None:
    """A load: spin on `cpu` (or wherever the scheduler puts it) until terminated."""
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    ready.set()
    while True:
        pass


def lateness(
    times: np.ndarray, work: np.ndarray, waits: list[tuple[float, float]], planned: int
) -> tuple[np.ndarray, int]:
    """Each tick's lateness (s) after tick 0, against its own deadline, and how many ticks ran without a wait
    (overrun ticks). `times`: the log's tick times (s since tick 0); `work`: time.monotonic() when each tick's
    CPG step began (ticks 1..); `waits`: (deadline, returned) of every wait, the ramps' too; `planned`: the
    trial's tick count (the loop never numbers a tick past it)."""
    t0 = float(np.min(work - times[1:]))  # the tick's clock reading comes a few microseconds before its work
    ticks = t0 + times  # on the monotonic clock, at most those few microseconds late
    deadline = np.full(len(times), np.nan)
    for wait_deadline, returned in waits:  # a wait belongs to the first tick read after it returned
        i = int(np.searchsorted(ticks, returned))
        if 1 <= i < len(times):
            deadline[i] = wait_deadline
    skipped = np.isnan(deadline)
    skipped[0] = False
    k = np.minimum(np.floor(times * RATE_HZ), planned)
    deadline[skipped] = t0 + k[skipped] / RATE_HZ
    return work - deadline[1:], int(skipped.sum())


def one_trial(duration: float, use_realtime: bool, settings: realtime.RealtimeConfig) -> dict:
    """One trial of `duration` s on 16 hinges, timed tick by tick: its figures (ms), the loop's overruns and the
    trial thread's real time."""
    topo = topology(load_body("spider17"))  # 16 hinges
    n = len(topo.oscillators)
    chip = FakePCA9685()
    servos = Pca9685Servos(FakeI2C(chip), channels=list(range(n)))
    spec = load_module_set()
    clock = RecordingClock()
    loop = ControlLoop(
        PulseMap([ServoMapping()] * n, [ServoCalibration()] * n, spec.hinge.range_rad),
        servos,
        ramp_speed_rad_s=50.0,
        clock=clock,
    )
    cpg = Cpg.from_weights(
        n, topo.couplings, np.random.default_rng(1).uniform(-1.5, 1.5, topo.n_weights), spec.hinge.range_rad
    )
    work, cpu, sent = timed(cpg, servos, chip)
    log, thread = on_trial_thread(loop, cpg, duration, use_realtime, settings)
    late, overrun_ticks = lateness(log.times[: log.ticks], np.array(work), clock.waits, int(round(duration * RATE_HZ)))
    late_ms, cpu_ms = late * 1000.0, np.array(cpu) * 1000.0
    return {
        "hinges": n,
        "ticks": log.ticks,
        "overruns": log.overruns,
        "overrun_ticks": overrun_ticks,
        "late_ms_p50": float(np.percentile(late_ms, 50)),
        "late_ms_p99": float(np.percentile(late_ms, 99)),
        "late_ms_max": float(late_ms.max()),
        "worst_tick": int(np.argmax(late_ms)) + 1,
        "late_ms_over_2": int((late_ms > 2.0).sum()),
        "cpu_ms_median": float(np.median(cpu_ms)),
        "cpu_ms_p99": float(np.percentile(cpu_ms, 99)),
        "i2c_bytes_per_tick": float(np.median(sent)),
        "trial_thread": thread,
    }


def timed(cpg: Cpg, servos: Pca9685Servos, chip: FakePCA9685) -> tuple[list[float], list[float], list[int]]:
    """Wraps `cpg.step` and `servos.write` to record each tick's work as it runs: when it began
    (time.monotonic()), its CPU time from the CPG step (after the wait) to the end of the I2C write, and the
    bytes the write sent. The three lists, filled as the loop runs."""
    work, cpu, started, sent = [], [], [0.0], []
    original_step, original_write = cpg.step, servos.write

    def timed_step(dt):
        work.append(time.monotonic())
        started[0] = time.thread_time()
        return original_step(dt)

    def timed_write(pulses):
        before = chip.bytes_written
        original_write(pulses)
        sent.append(chip.bytes_written - before)
        if started[0]:
            cpu.append(time.thread_time() - started[0])
            started[0] = 0.0

    cpg.step, servos.write = timed_step, timed_write
    return work, cpu, sent


def on_trial_thread(
    loop: ControlLoop, cpg: Cpg, duration: float, use_realtime: bool, settings: realtime.RealtimeConfig
) -> tuple[TrialLog, dict | None]:
    """`loop` run on a thread of its own, as robotd's trial thread does (with real time: applied to that thread
    and no gc during the trial); its log, and what real time the thread got (None without it)."""
    result: dict = {}

    def trial() -> None:
        if use_realtime:
            result["thread"] = realtime.apply_to_current_thread(settings)
            with realtime.trial_gc(settings.pause_gc):
                result["log"] = loop.run(cpg, RATE_HZ, duration, threading.Event())
        else:
            result["log"] = loop.run(cpg, RATE_HZ, duration, threading.Event())

    thread = threading.Thread(target=trial, name="trial")
    thread.start()
    thread.join()
    return result["log"], result.get("thread")


def loaded(cpus: list[int | None], run):
    """`run()` while a busy loop spins on each of `cpus`; the load processes are killed after."""
    context = multiprocessing.get_context("spawn")
    processes, events = [], []
    for cpu in cpus:
        ready = context.Event()
        processes.append(context.Process(target=busy, args=(cpu, ready), daemon=True))
        events.append(ready)
    try:
        for process in processes:
            process.start()
        for ready in events:
            ready.wait(30)
        return run()
    finally:
        for process in processes:
            process.kill()
        for process in processes:
            process.join()


def trials(
    modes: list[bool], repeat: int, duration: float, settings: realtime.RealtimeConfig, load_cpus: list[int | None]
) -> tuple[dict[str, list[dict]], dict | None]:
    """Each condition's trials, without and with load alternating `repeat` times, every plain mode before real
    time (it is applied to the whole process, and mlockall cannot be undone for the rest); each condition's
    results, and what real time was permitted (None without it)."""
    runs: dict[str, list[dict]] = {}
    report = None
    for use_realtime in modes:
        if use_realtime:
            report = realtime.apply(settings, log_now=False)
        for _ in range(repeat):
            for load in (False, True):
                name = f"{'realtime' if use_realtime else 'plain'}, {'load' if load else 'no load'}"
                run = functools.partial(one_trial, duration, use_realtime, settings)
                runs.setdefault(name, []).append(loaded(load_cpus, run) if load else run())
    return runs, report


def conditions(runs: dict[str, list[dict]], modes: list[bool]) -> dict[str, dict]:
    """Each condition's figures, the median over its repeats (with its tick count and the last trial thread's
    real time), then each mode's load / no load ratio of each figure (None where no load gave 0)."""
    summary = {}
    for name, results in runs.items():
        summary[name] = {figure: float(np.median([r[figure] for r in results])) for figure in FIGURES}
        summary[name]["ticks"] = results[0]["ticks"]
        summary[name]["trial_thread"] = results[-1]["trial_thread"]
    for use_realtime in modes:
        prefix = "realtime" if use_realtime else "plain"
        quiet, busy_ = summary[f"{prefix}, no load"], summary[f"{prefix}, load"]
        summary[f"{prefix}, ratio"] = {f: busy_[f] / quiet[f] if quiet[f] else None for f in FIGURES}
    return summary


def print_realtime(report: dict) -> None:
    """What real time this machine permitted, and each fallback where it did not."""
    permitted = [
        f"SCHED_FIFO {report['sched_fifo']}" if report["sched_fifo"] else "",
        f"affinity {report['affinity']}" if report["affinity"] else "",
        "mlockall" if report["mlockall"] else "",
        "gc frozen",
    ]
    print(f"real time permitted: {', '.join(p for p in permitted if p)}")
    for fallback in report["fallbacks"]:
        print(f"  fallback: {fallback}")


def print_table(summary: dict[str, dict]) -> None:
    """A line per condition: lateness (ms), ticks over 2 ms, CPU time per tick (ms) and overruns; a ratio's line
    gives each figure's load / no load."""
    print(
        f"{'':22} {'late p50':>9} {'p99':>8} {'max':>8} {'> 2 ms':>7}  {'cpu med':>8} {'p99':>7}  {'overruns':>8} "
        "(ticks)"
    )
    for name, row in summary.items():
        if name.endswith("ratio"):
            cells = [f"x{row[f]:.2f}" if row[f] is not None else "-" for f in FIGURES]
            print(
                f"{name:22} {cells[0]:>9} {cells[1]:>8} {cells[2]:>8} {cells[3]:>7}  {cells[4]:>8} {cells[5]:>7}  "
                f"{cells[6]:>8}"
            )
        else:
            print(
                f"{name:22} {row['late_ms_p50']:>6.3f} ms {row['late_ms_p99']:>5.3f} ms {row['late_ms_max']:>5.2f} "
                f"ms {row['late_ms_over_2']:>7g}  {row['cpu_ms_median']:>5.3f} ms {row['cpu_ms_p99']:>7.3f}  "
                f"{row['overruns']:>8g} ({row['overrun_ticks']:g})"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per trial")
    parser.add_argument(
        "--repeat", type=int, default=1, help="times each condition runs (alternating); figures are medians"
    )
    parser.add_argument("--realtime", choices=("on", "off", "both"), default="on")
    parser.add_argument("--cpu", type=int, default=None, help="the loop's cpu (default: the last of this process's)")
    parser.add_argument("--priority", type=int, default=50)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    cpus = sorted(os.sched_getaffinity(0))
    loop_cpu = cpus[-1] if args.cpu is None else args.cpu
    others = [c for c in cpus if c != loop_cpu]
    load_cpus: list[int | None] = others or [None]  # one busy loop on each other core (one anywhere on a single core)
    settings = realtime.RealtimeConfig(priority=args.priority, cpu=loop_cpu)
    modes = {"on": [True], "off": [False], "both": [False, True]}[args.realtime]
    runs, report = trials(modes, args.repeat, args.duration, settings, load_cpus)
    summary = conditions(runs, modes)
    first = next(iter(runs.values()))[0]
    print(
        f"{first['hinges']} hinges at {RATE_HZ:g} Hz, {args.duration:g} s per trial, {args.repeat} repeat(s); the "
        f"loop on cpu {loop_cpu}, load: {len(load_cpus)} busy loop(s) on cpu(s) "
        f"{', '.join('any' if c is None else str(c) for c in load_cpus)}; I2C {first['i2c_bytes_per_tick']:.1f} "
        "bytes per tick"
    )
    if report is not None:
        print_realtime(report)
    print_table(summary)
    if args.json:
        print(
            json.dumps(
                {
                    "hinges": first["hinges"],
                    "rate_hz": RATE_HZ,
                    "duration_s": args.duration,
                    "repeat": args.repeat,
                    "loop_cpu": loop_cpu,
                    "load_cpus": load_cpus,
                    "realtime": report,
                    "conditions": summary,
                    "runs": runs,
                },
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
