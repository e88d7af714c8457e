"""The directed-locomotion fitness (paper section 3.4, equations 5-9): one implementation for simulated
and real trials, plus the interpretable metrics.

The target direction beta0 is relative to the robot's heading at the start, positive counter-clockwise
(seen from above): +40 degrees is ahead and to the robot's left. Positions are sampled at every 10 % of the
trial (11 points: start, 10 %, ..., end); L sums the 10 segments between them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .errors import TrajectoryError
from .trajectory import Trajectory

OMEGA = 0.01  # penalty factor of equation 7
EPSILON = 1e-10  # the "infinitesimal constant" of equation 9
SEGMENTS = 10


@dataclass(frozen=True)
class Score:
    fitness: float
    speed_m_per_min: float  # signed distance D along the target per minute
    deviation_deg: float  # delta
    distance_m: float  # D, signed projection of the displacement on the target line
    penalty: float  # P = omega * distance from the end point to the target line
    path_length_m: float  # L over the sampled positions
    displacement_m: float  # |p1 - p0|
    duration_s: float
    heading_deg: float  # the start heading the target is relative to
    direction_deg: float  # the target, relative to that heading
    samples: list[list[float]]  # [t, x, y] at every 10 % of the trial

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def ahead_left_m(self) -> tuple[float, float]:
        """The displacement in the start heading's frame (ahead, to the left): with the path length, all that
        the fitness for any direction depends on (`displacement_fitness`)."""
        (_, x0, y0), (_, x1, y1) = self.samples[0], self.samples[-1]
        c, s = math.cos(math.radians(self.heading_deg)), math.sin(math.radians(self.heading_deg))
        return c * (x1 - x0) + s * (y1 - y0), c * (y1 - y0) - s * (x1 - x0)


def directed_fitness(
    points: np.ndarray, target_rad: float, omega: float = OMEGA
) -> tuple[float, float, float, float, float]:
    """Equations 5-9 for sampled positions (first = start, last = end) and an absolute target angle.

    Returns (F, delta, D, P, L).
    """
    length = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
    fitness, delta, distance, penalty = displacement_fitness(points[-1] - points[0], length, target_rad, omega)
    return float(fitness), float(delta), float(distance), float(penalty), length


def displacement_fitness(
    d: np.ndarray, length: np.ndarray | float, target_rad: float, omega: float = OMEGA
) -> tuple[np.ndarray, ...]:
    """Equations 5-9 from all they depend on: the displacement `d` (x, y on the last axis), the path length L
    and the target angle, in one frame. Arrays broadcast: a learner scores many predicted outcomes at once.

    Returns (F, delta, D, P).
    """
    d = np.asarray(d, dtype=float)
    dx, dy = d[..., 0], d[..., 1]
    gap = np.abs(np.arctan2(dy, dx) - target_rad) % (2 * math.pi)
    delta = np.where(gap > math.pi, 2 * math.pi - gap, gap)  # equation 5
    along = dx * math.cos(target_rad) + dy * math.sin(target_rad)
    distance = np.where(delta < math.pi / 2, np.abs(along), -np.abs(along)) + 0.0  # equation 6 (+0.0: no -0)
    penalty = omega * np.abs(dx * math.sin(target_rad) - dy * math.cos(target_rad))  # equation 7
    fitness = np.abs(distance) / (length + EPSILON) * (distance / (delta + 1.0) - penalty) + 0.0  # eq. 9 (+0.0: no -0)
    return fitness, delta, distance, penalty


def score(trajectory: Trajectory, direction_deg: float, heading_rad: float | None = None) -> Score:
    """Score a trajectory for a target `direction_deg` relative to the start heading.

    The start heading is `heading_rad` if given, else the trajectory's first yaw, else 0 (the +x axis).
    """
    if heading_rad is None:
        heading_rad = float(trajectory.yaw[0]) if trajectory.yaw is not None else 0.0
    duration = trajectory.duration
    if not duration > 0:
        raise TrajectoryError("a trajectory must span a positive time to be scored")
    times = trajectory.t[0] + duration * np.arange(SEGMENTS + 1) / SEGMENTS
    points = trajectory.positions_at(times)
    fitness, delta, distance, penalty, length = directed_fitness(points, heading_rad + math.radians(direction_deg))
    return Score(
        fitness=fitness,
        speed_m_per_min=distance / duration * 60.0,
        deviation_deg=math.degrees(delta),
        distance_m=distance,
        penalty=penalty,
        path_length_m=length,
        displacement_m=float(np.linalg.norm(points[-1] - points[0])),
        duration_s=duration,
        heading_deg=math.degrees(heading_rad),
        direction_deg=float(direction_deg),
        samples=[[float(t), float(x), float(y)] for t, (x, y) in zip(times, points)],
    )
