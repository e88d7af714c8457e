"""The controller runtime: one controller's run, the same program on the robot and in the simulator.

Revolve2's brain instance is the model: a controller file (stateless) makes a runtime (stateful) that the
caller drives with the time steps it measured and that reaches the joints only through a `JointOutput`.
A run is

    reset -> ramp_in(dt) until done -> (rest REST_S) -> start -> tick(dt) ... -> ramp_out(dt) until done

The ramps move every joint from where it was last commanded toward the target by at most
`ramp_speed * dt` per step (from neutral to the CPG's first targets before the trial, back to neutral after
it); the caller then holds that pose for REST_S, so the body has settled when the start pose is taken
(t = 0, on the robot and in the simulator alike); `start` commands the trial's first targets; each `tick(dt)`
integrates the CPG over dt and commands its outputs. robotd's loop makes the calls on the wall clock
(`firmware.loop`), the simulator on simulated time (`sim.simulator`): only the clock and the output differ.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from .cpg import Cpg
from .steering import Steer, Steering

RAMP_SPEED_RAD_S = 1.0  # joint speed of the ramps, on the robot and in the simulator alike
REST_S = 0.5  # the rest at the CPG's first targets between the ramp in and t = 0, on the robot and in the simulator


class JointOutput(Protocol):
    """Where commanded joint angles (radians, hinge order) go: servo pulses on the robot, PyBullet motor
    targets in the simulator."""

    count: int

    def command(self, angles: np.ndarray) -> None: ...


class ControllerRuntime:
    """`steering` (the controller file's) lets `steer` bend the gait from tick to tick (`core.steering`)."""

    def __init__(
        self,
        cpg: Cpg,
        output: JointOutput,
        ramp_speed_rad_s: float = RAMP_SPEED_RAD_S,
        steering: Steering | None = None,
    ) -> None:
        if cpg.n != output.count:
            raise ValueError(f"the CPG has {cpg.n} oscillators but the output drives {output.count} joints")
        if steering is not None and len(steering.gains) != cpg.n:
            raise ValueError(f"{len(steering.gains)} steering gains for {cpg.n} oscillators")
        self.cpg, self.output, self.ramp_speed = cpg, output, float(ramp_speed_rad_s)
        self.steering = None if steering is None else Steer(steering)
        self.angles = np.zeros(output.count)  # last commanded; the joints start at neutral

    def reset(self) -> None:
        """The CPG back to its initial state (every run starts from the same state)."""
        self.cpg.reset()

    def ramp_in(self, dt: float) -> bool:
        """One step toward the CPG's first targets; True (and nothing commanded) once they are reached."""
        return self._ramp(self.cpg.outputs(), dt)

    def ramp_out(self, dt: float) -> bool:
        """One step back toward neutral; True (and nothing commanded) once there."""
        return self._ramp(np.zeros(self.output.count), dt)

    def start(self) -> np.ndarray:
        """Tick 0: command the CPG's current outputs (a buffer the next tick overwrites)."""
        return self._command(self.cpg.outputs())

    def steer(self, u: float) -> None:
        """Ask for turn signal u in [-1, 1] from the next tick on (`core.steering`); 0 is the open-loop gait."""
        if self.steering is None:
            raise ValueError("this controller has no steering gains (its file has no `steering` section)")
        self.steering.request(u)

    def tick(self, dt: float) -> np.ndarray:
        """Integrate the CPG over dt seconds and command its outputs, steered (a buffer the next tick overwrites)."""
        outputs = self.cpg.step(dt)
        if self.steering is not None:
            self.steering.advance(dt)
            self.steering.apply(outputs)
        return self._command(outputs)

    def _command(self, targets: np.ndarray) -> np.ndarray:
        self.output.command(targets)
        self.angles[:] = targets
        return targets

    def _ramp(self, target: np.ndarray, dt: float) -> bool:
        if np.allclose(self.angles, target, atol=1e-9):
            return True
        step = self.ramp_speed * dt
        self.angles += np.clip(target - self.angles, -step, step)
        self.output.command(self.angles)
        return False
