"""Steering: a turn signal that bends the running gait, the same code in the simulator and in robotd.

A signal u in [-1, 1] scales each oscillator's output by (1 + u * gain_i): +1 turns the robot left (counter-
clockwise seen from above), -1 right, 0 is the open-loop gait. The gains are the controller file's, one per
oscillator; they are learned for each gait in the simulator (`robotctl steering learn`), because no rule from the
body's geometry alone turns every gait the same way: scaling the left hinges' amplitude up by 10 % turns spider9's
gaits left by 35-57 degrees a minute but gecko7's right, and babyA's a few degrees either way
(docs/steering.md).

The runtime slews the applied signal by at most SLEW_PER_S per second, so a step in the request (or a stream
that stops, which sets it back to 0) changes a joint's target by at most MAX_GAIN * amplitude * SLEW_PER_S rad/s,
below the ramps' speed: never a jump.
"""

from __future__ import annotations

import math
from dataclasses import field
from typing import Any

import numpy as np

from .schema import rule, schema

MAX_GAIN = 0.5  # an oscillator's output changes by at most half of itself at full turn
SLEW_PER_S = 1.0  # the applied signal's change per second: -1 to +1 in 2 s


@schema
class Steering:
    """The controller file's `steering` section: per oscillator, the share its output grows by at u = +1."""

    gains: tuple[float, ...] = rule(
        f"one number per oscillator in [-{MAX_GAIN}, {MAX_GAIN}]",
        lambda gains: all(math.isfinite(g) and abs(g) <= MAX_GAIN for g in gains),
    )
    provenance: dict[str, Any] = field(default_factory=dict)  # free-form: how the gains were learned


def signal_error(value: object) -> str | None:
    """Why `value` is not a steering signal (None if it is one): a signal out of range is refused, not clamped."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return f"{value!r} is not a finite number"
    if not -1.0 <= value <= 1.0:
        return f"{value!r} is outside [-1, 1]"
    return None


class Steer:
    """The steering state of one run: the signal asked for, the one applied (slewed), and the output scaling."""

    def __init__(self, steering: Steering) -> None:
        self.gains = np.asarray(steering.gains, dtype=float)
        self.requested = 0.0
        self.applied = 0.0
        self._scale = np.ones(self.gains.size)

    def request(self, u: float) -> None:
        problem = signal_error(u)
        if problem is not None:
            raise ValueError(f"steering signal {problem}")
        self.requested = float(u)

    def advance(self, dt: float) -> None:
        """Move the applied signal toward the requested one over dt seconds."""
        step = SLEW_PER_S * dt
        self.applied += min(step, max(-step, self.requested - self.applied))

    def apply(self, outputs: np.ndarray) -> np.ndarray:
        """The outputs, scaled in place for the applied signal."""
        np.multiply(self.gains, self.applied, out=self._scale)
        self._scale += 1.0
        outputs *= self._scale
        return outputs
