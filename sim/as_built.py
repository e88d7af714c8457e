"""The robot as built: how a hand-assembled robot's hardware differs from the simulator's model, the seeded draw
of one such robot, and what that does to a simulated one. The virtual lab's robots are drawn from here (their
hidden truth), and so can the robots a learner judges its candidates on (`simulator.evaluate(..., as_built=)`).

A `Gap` holds the settings (`--gap default`, `--gap none`, or a TOML file of them); `hidden_truth` draws from
it, for one robot, what a hand-assembled robot has: per servo, a neutral error and whether it was mounted the
other way round; for the body, its friction and each link's mass off the spec's. The servo model's parts
(`servo_model.ServoModel`) apply to every servo of every robot alike. `Gap.after_wizard` is what is left once the
servo wizard has calibrated such a robot: residual neutral errors of a few microseconds, no flips.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..core.errors import FileFormatError, SettingsError
from ..core.files import read_toml
from ..core.pulses import ServoMapping
from ..core.schema import load, rule, schema

RESIDUAL_US = 7.0  # the servo wizard's offsets lay within -7.5..+7.0 us of the hidden errors (the lab, default gap)


_AT_LEAST_0 = "a finite number >= 0"
_SHARE = "a number in [0, 1)"


@schema
class Gap:
    neutral_error_us: float = rule(
        _AT_LEAST_0, lambda v: v >= 0, default=40.0
    )  # each servo's neutral off by up to this, uniformly
    flipped_share: float = rule(
        _SHARE, lambda v: 0 <= v < 1, default=0.25
    )  # this share of a robot's servos (at least one, when above 0) mounted the other way round
    torque_speed_line: bool = True  # the servo model's parts (SimConfig's), on every servo
    deadband_us: float = rule(_AT_LEAST_0, lambda v: v >= 0, default=4.0)  # a hobby servo's deadband: 3-8 us
    backlash_deg: float = rule(_AT_LEAST_0, lambda v: v >= 0, default=1.0)
    latency_s: float = rule(
        _AT_LEAST_0, lambda v: v >= 0, default=0.02
    )  # a PWM frame and the servo's own processing; whole physics steps
    friction_spread: float = rule(
        _SHARE, lambda v: 0 <= v < 1, default=0.2
    )  # the robot's friction is the spec's times a uniform draw in 1 +- this
    mass_spread: float = rule(
        _SHARE, lambda v: 0 <= v < 1, default=0.05
    )  # each link's mass and inertia, times a uniform draw in 1 +- this

    def servo_config(self, config, degrees_per_us: float):
        """`config` (a `SimConfig`) with this gap's servo model (the deadband turned from pulse to joint angle)."""
        return replace(
            config,
            torque_speed_line=self.torque_speed_line,
            deadband_rad=math.radians(self.deadband_us * degrees_per_us),
            backlash_rad=math.radians(self.backlash_deg),
            latency_s=self.latency_s,
        )

    def after_wizard(self, residual_us: float = RESIDUAL_US) -> Gap:
        """The same robots once the servo wizard has calibrated them: what learning for them should face."""
        return replace(self, neutral_error_us=residual_us, flipped_share=0.0)


NONE = Gap(0.0, 0.0, False, 0.0, 0.0, 0.0, 0.0, 0.0)
GAPS = {"default": Gap(), "none": NONE}


def load_gap(name_or_path: str) -> Gap:
    """`default`, `none`, or a TOML file of `Gap` fields (the rest are the default's)."""
    if name_or_path in GAPS:
        return GAPS[name_or_path]
    if not Path(name_or_path).is_file():
        raise SettingsError(
            f"gap {name_or_path!r}: expected {', '.join(GAPS)} or a TOML file of gap settings (no such file)"
        )
    return load(Gap, read_toml(name_or_path, FileFormatError, "gap file"), name_or_path, FileFormatError)


@dataclass(frozen=True)
class ServoTruth:
    """How one servo really is: the error of its neutral and which way it really turns."""

    neutral_error_us: float = 0.0
    direction: int = 1


@dataclass(frozen=True)
class RobotTruth:
    servos: tuple[ServoTruth, ...]
    friction_scale: float = 1.0
    mass_scales: tuple[float, ...] = ()  # per link (base first); empty: every link as specified


def hidden_truth(servos: int, links: int, gap: Gap, rng: np.random.Generator) -> RobotTruth:
    """One robot's truth, drawn from `gap`; with `NONE`, servos and body exactly as specified."""
    if servos < 1 or links < 1:
        raise SettingsError(f"a robot needs servos and links (got {servos} and {links})")
    errors = rng.uniform(-gap.neutral_error_us, gap.neutral_error_us, servos)
    flips = max(1, round(gap.flipped_share * servos)) if gap.flipped_share > 0 else 0
    flipped = set(rng.choice(servos, size=flips, replace=False).tolist())
    truth = tuple(ServoTruth(round(float(e), 1) + 0.0, -1 if i in flipped else 1) for i, e in enumerate(errors))
    friction = float(rng.uniform(1 - gap.friction_spread, 1 + gap.friction_spread))
    masses = (
        tuple(float(m) for m in rng.uniform(1 - gap.mass_spread, 1 + gap.mass_spread, links))
        if gap.mass_spread > 0
        else ()
    )
    return RobotTruth(truth, friction, masses)


def truth_document(truth: RobotTruth, hinge_ids: list[str]) -> dict:
    """The truth as `.truth.json` keeps it."""
    return {
        "servos": {
            h: {"neutral_error_us": t.neutral_error_us, "direction": t.direction}
            for h, t in zip(hinge_ids, truth.servos)
        },
        "friction_scale": truth.friction_scale,
        "mass_scales": list(truth.mass_scales),
    }


class TrueServos:
    """What servos of this truth turn to for the pulses they are sent, with the robot's `mappings` (robotd.toml's):

        angle = direction_true * (pulse - (neutral + neutral_error_us)) * degrees_per_us

    clipped to the joint range."""

    def __init__(self, truth: RobotTruth, mappings: tuple[ServoMapping, ...], range_rad: float) -> None:
        self.neutral = np.array([m.neutral_us + t.neutral_error_us for m, t in zip(mappings, truth.servos)])
        self.scale = np.radians([t.direction * m.degrees_per_us for m, t in zip(mappings, truth.servos)])
        self.range_rad = range_rad

    def angles(self, pulses: np.ndarray) -> np.ndarray:
        return np.clip((pulses - self.neutral) * self.scale, -self.range_rad, self.range_rad)


def vary(world, truth: RobotTruth) -> None:
    """The truth's friction and link masses (inertia scaled with the mass) on a `world.World`'s robot."""
    c, robot, spec = world.client, world.robot, world.geometry.modules.friction
    for k, link in enumerate(range(-1, c.getNumJoints(robot))):
        c.changeDynamics(robot, link, lateralFriction=math.sqrt(spec) * truth.friction_scale)
        if truth.mass_scales:
            mass, _, inertia = c.getDynamicsInfo(robot, link)[:3]
            scale = truth.mass_scales[k]
            c.changeDynamics(robot, link, mass=mass * scale, localInertiaDiagonal=[v * scale for v in inertia])


@dataclass(frozen=True)
class AsBuilt:
    """One robot as built, for the simulator: the gap it was drawn from (its servo model) and its truth."""

    gap: Gap
    truth: RobotTruth
    mappings: tuple[ServoMapping, ...]

    @classmethod
    def draw(cls, servos: int, links: int, gap: Gap, seed, mapping: ServoMapping = ServoMapping()) -> AsBuilt:
        """A robot with `servos` hinges and `links` links drawn from `gap` with `seed` (an int or a sequence of
        ints: the same seed, the same robot); every servo with `mapping`."""
        return cls(gap, hidden_truth(servos, links, gap, np.random.default_rng(seed)), (mapping,) * servos)
