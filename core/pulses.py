"""Joint angle -> calibrated servo pulse width, clamped to the servo's safe limits, and back.

Per hinge the daemon's configuration gives the servo's pulse mapping (neutral, min and max pulse in
microseconds, degrees per microsecond); the calibration file (written by the calibration wizard) gives an
offset, a direction and safe limits. Clamping happens here and only here, every tick:
    pulse = neutral + offset + direction * clip(angle, -range, +range) / degrees_per_us
    pulse = clip(pulse, max(min, safe_min), min(max, safe_max))
Servo backends refuse a pulse they cannot produce instead of clamping it again. The simulator runs the same
map: `told` gives the angles the pulses turn servos that match the calibration to, so the clamps the robot
applies are simulated too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .errors import ConfigError
from .schema import rule, schema


@dataclass(frozen=True)
class ServoMapping:
    neutral_us: float = 1500.0
    min_us: float = 500.0
    max_us: float = 2500.0
    degrees_per_us: float = 0.096  # +-60 deg over +-625 us, as Revolve2's V1 HAT

    def __post_init__(self) -> None:
        if not (self.min_us < self.neutral_us < self.max_us) or self.degrees_per_us <= 0:
            raise ConfigError(f"servo mapping needs min < neutral < max and degrees_per_us > 0, got {self}")


@schema
class ServoCalibration:
    """A servo's calibration (the servo wizard's): its neutral's offset, which way it turns, its safe limits."""

    offset_us: float = 0.0
    direction: int = rule("+1 or -1", lambda v: v in (1, -1), default=1)
    safe_min_us: float = rule(
        "a pulse width in us, or -Infinity", lambda v: not math.isnan(v), default=-math.inf, finite=False
    )
    safe_max_us: float = rule(
        "a pulse width in us, or Infinity", lambda v: not math.isnan(v), default=math.inf, finite=False
    )

    def __post_init__(self) -> None:
        if not self.safe_min_us < self.safe_max_us:
            raise ConfigError(
                f"calibration needs safe_min_us < safe_max_us, got {self.safe_min_us:g} and {self.safe_max_us:g}"
            )

    def limits(self, mapping: ServoMapping) -> tuple[float, float]:
        """The pulses this servo may be sent: its configured range within its safe limits."""
        return max(mapping.min_us, self.safe_min_us), min(mapping.max_us, self.safe_max_us)

    def check(self, mapping: ServoMapping) -> None:
        """Refuse a calibration this servo cannot follow: its neutral (neutral + offset) outside the
        servo's pulse range or its own safe limits, or finite safe limits outside the pulse range."""
        centre = mapping.neutral_us + self.offset_us
        low, high = self.limits(mapping)
        if not low <= centre <= high:
            raise ConfigError(
                f"calibrated neutral {centre:g} us (neutral {mapping.neutral_us:g} + offset {self.offset_us:g}) "
                f"is outside {low:g} .. {high:g} us"
            )
        for name in ("safe_min_us", "safe_max_us"):
            value = getattr(self, name)
            if math.isfinite(value) and not mapping.min_us <= value <= mapping.max_us:
                raise ConfigError(
                    f"calibration {name} {value:g} us is outside the servo's {mapping.min_us:g} .. "
                    f"{mapping.max_us:g} us"
                )


class PulseMap:
    """Vectorised angle -> pulse conversion for all hinges, in hinge order."""

    def __init__(
        self, mappings: Sequence[ServoMapping], calibrations: Sequence[ServoCalibration], joint_range_rad: float
    ) -> None:
        if len(mappings) != len(calibrations):
            raise ValueError(f"{len(mappings)} servo mappings but {len(calibrations)} calibrations")
        self.joint_range_deg = math.degrees(joint_range_rad)
        self._centre = np.array([m.neutral_us + c.offset_us for m, c in zip(mappings, calibrations)])
        self._scale = np.array([c.direction / m.degrees_per_us for m, c in zip(mappings, calibrations)])
        self.servo_min = np.array([m.min_us for m in mappings])
        self.servo_max = np.array([m.max_us for m in mappings])
        self.low, self.high = np.array([c.limits(m) for m, c in zip(mappings, calibrations)]).reshape(-1, 2).T
        self._out = np.empty(len(mappings))
        # The angles at which the pulse reaches `low` and `high` (swapped for a flipped servo), within the joint
        # range: every command between them reaches the servo unchanged, the others stop at them.
        at_low = np.radians((self.low - self._centre) / self._scale)
        at_high = np.radians((self.high - self._centre) / self._scale)
        self.angle_low = np.clip(np.minimum(at_low, at_high), -joint_range_rad, joint_range_rad)
        self.angle_high = np.clip(np.maximum(at_low, at_high), -joint_range_rad, joint_range_rad)
        self._told = np.empty(len(mappings))

    @classmethod
    def uncalibrated(cls, count: int, joint_range_rad: float) -> PulseMap:
        """Default servo mappings, no calibration: what the simulator runs unless it is given a robot's map."""
        return cls([ServoMapping()] * count, [ServoCalibration()] * count, joint_range_rad)

    @property
    def count(self) -> int:
        return len(self._out)

    @property
    def us_per_rad(self) -> np.ndarray:
        """Each servo's pulse change per radian of joint angle: what a joint speed is in pulses."""
        return np.asarray(np.abs(self._scale) * math.degrees(1.0), dtype=float)

    @property
    def neutral(self) -> np.ndarray:
        """The calibrated neutral pulses (angle 0), clamped like any other."""
        return np.asarray(np.clip(self._centre, self.low, self.high), dtype=float)

    def pulses(self, angles_rad: np.ndarray) -> np.ndarray:
        """Pulse widths for joint angles (a buffer reused by every call)."""
        np.degrees(angles_rad, out=self._out)
        np.clip(self._out, -self.joint_range_deg, self.joint_range_deg, out=self._out)
        self._out *= self._scale
        self._out += self._centre
        np.clip(self._out, self.low, self.high, out=self._out)
        return self._out

    def told(self, angles_rad: np.ndarray) -> np.ndarray:
        """The joint angles that servos matching the calibration turn to when commanded `angles_rad`: what
        `pulses` then the servo's own inverse give, as one clip to `angle_low`..`angle_high` (exact where no
        clamp bites; a buffer reused by every call)."""
        return np.clip(angles_rad, self.angle_low, self.angle_high, out=self._told)

    def pose(self, index: int, pulse_us: float) -> np.ndarray:
        """Every servo at its calibrated neutral but servo `index` at `pulse_us`, clamped to that servo's
        configured min and max (not its safe limits, which the calibration wizard is there to find)."""
        pulses = self.neutral.copy()
        pulses[index] = min(max(float(pulse_us), self.servo_min[index]), self.servo_max[index])
        return pulses
