"""The control loop at 50 Hz for 16 hinges over 60 s on the fake PCA9685 driver: CPU time per tick (median,
p99), tick jitter (lateness against the schedule: p50, p99, max) and I2C bytes per tick.

    python benchmarks/firmware_loop.py [--duration 60] [--json]
"""

from __future__ import annotations

import argparse
import json
import threading
import time

import numpy as np

from robotctl.core.cpg import Cpg
from robotctl.firmware.loop import ControlLoop
from robotctl.core.pulses import PulseMap, ServoCalibration, ServoMapping
from robotctl.firmware.servos.fake_pca9685 import FakeI2C, FakePCA9685
from robotctl.firmware.servos.pca9685 import Pca9685Servos
from robotctl.core.body import load_body
from robotctl.core.modules import load_module_set
from robotctl.core.topology import topology


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    topo = topology(load_body("spider17"))  # 16 hinges
    n = len(topo.oscillators)
    chip = FakePCA9685()
    servos = Pca9685Servos(FakeI2C(chip), channels=list(range(n)))
    spec = load_module_set()
    loop = ControlLoop(PulseMap([ServoMapping()] * n, [ServoCalibration()] * n, spec.hinge.range_rad), servos, ramp_speed_rad_s=50.0)
    cpg = Cpg.from_weights(n, topo.couplings, np.random.default_rng(1).uniform(-1.5, 1.5, topo.n_weights), spec.hinge.range_rad)
    # CPU time of a tick's work: from the CPG step (after the wait) to the end of the I2C write
    cpu, started, sent = [], [0.0], []
    original_step, original_write = cpg.step, servos.write

    def timed_step(dt):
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
    log = loop.run(cpg, 50.0, args.duration, threading.Event())
    ticks = log.ticks
    lateness = (log.times[:ticks] - np.round(log.times[:ticks] * 50.0) / 50.0) * 1000.0
    per_tick_cpu = np.array(cpu) * 1000.0
    bytes_per_tick = float(np.median(sent))
    result = {
        "hinges": n, "ticks": ticks, "overruns": log.overruns,
        "cpu_ms_median": float(np.median(per_tick_cpu)), "cpu_ms_p99": float(np.percentile(per_tick_cpu, 99)),
        "jitter_ms_p50": float(np.percentile(lateness, 50)), "jitter_ms_p99": float(np.percentile(lateness, 99)),
        "jitter_ms_max": float(lateness.max()), "i2c_bytes_per_tick": bytes_per_tick,
    }
    print(f"{n} hinges, {ticks} ticks at 50 Hz, {log.overruns} overruns")
    print(f"CPU per tick: median {result['cpu_ms_median']:.3f} ms, p99 {result['cpu_ms_p99']:.3f} ms (CPG step, pulses, I2C write)")
    print(f"tick jitter: p50 {result['jitter_ms_p50']:.3f} ms, p99 {result['jitter_ms_p99']:.3f} ms, max {result['jitter_ms_max']:.3f} ms")
    print(f"I2C: {bytes_per_tick:.1f} bytes per tick")
    if args.json:
        print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
