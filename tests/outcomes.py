"""What a learner is told in tests whose objective is a fitness: the fitness itself, or (a learner told outcomes)
an outcome with that fitness toward 0 degrees: straight ahead, or straight back for a negative one."""

import math

import numpy as np


def outcomes(values) -> np.ndarray:
    """(ahead, left, path length) rows whose fitness toward 0 degrees is `values` (to 1e-9)."""
    v = np.asarray(values, dtype=float)
    ahead = np.where(v >= 0, v, v * (math.pi + 1.0))  # backwards: the fitness is -|D| / (pi + 1)
    return np.column_stack([ahead, np.zeros_like(v), np.abs(ahead)])


def told(learner, values) -> np.ndarray:
    return outcomes(values) if learner.told_outcomes else np.asarray(values, dtype=float)
