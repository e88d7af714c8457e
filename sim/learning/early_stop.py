"""Early stopping: an evaluation that cannot win is stopped part way, and scored by where it was heading.

At `at` of the trial (a share of its duration) a candidate is projected to the end: its displacement and path
length so far, times duration / elapsed. The fitness (equations 5-9) is a ratio of lengths times a length, so the
projection's fitness is the partial trajectory's own times that factor, its deviation and speed the same. If the
projection is below `below` times the run's incumbent (its best full evaluation before the batch) for every
direction the run learns, the trial stops there: the learner is told the projection, and the store keeps it
marked (`cut_s`), never as a run's best or on its curve: every fitness a run reports is a full evaluation.

Why these numbers (docs/learning.md, "Early stopping"; `scripts/early_stop.py offline`): over 11,037 stored
trials of 20 turbo runs, stopping at half time below 0.3 of the incumbent stops 66 % of them; 9 of those would have
beaten their incumbent in full, none of them its run's final best. Judged at a quarter of the trial, the same rule
loses 3 runs' final bests; below 0.5, 1.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ...core.errors import SettingsError
from ...core.fitness import score
from ...core.trajectory import Trajectory

PROJECTED = ("fitness", "distance", "path_length", "ahead", "left")  # the store's columns that grow with time


@dataclass(frozen=True)
class EarlyStop:
    at: float = 0.5  # when to judge, as a share of the trial's duration
    below: float = 0.3  # stop below this share of the incumbent's fitness

    def __post_init__(self) -> None:
        for name, value in (("at", self.at), ("below", self.below)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 < value < 1.0:
                raise SettingsError(f"early stop {name} = {value!r}: expected a number between 0 and 1 (exclusive)")

    @classmethod
    def parse(cls, text: str) -> EarlyStop:
        """From the option as typed: AT,BELOW (e.g. 0.5,0.3)."""
        parts = text.split(",")
        try:
            if len(parts) != 2:
                raise ValueError
            at, below = (float(p) for p in parts)
        except ValueError:
            raise SettingsError(
                f"--early-stop {text!r}: expected AT,BELOW, two shares between 0 and 1 (e.g. 0.5,0.3: at half "
                "the trial, stop below 0.3 of the incumbent)"
            ) from None
        return cls(at, below)

    def config(self) -> dict:
        return asdict(self)

    def thresholds(self, incumbents: list[float | None]) -> tuple[float, ...]:
        """Per direction, the fitness a projection must reach to go on; none while a direction has no incumbent
        that moved toward it (nothing to compare with)."""
        if any(i is None or not i > 0 for i in incumbents):
            return ()
        return tuple(self.below * float(i) for i in incumbents)  # type: ignore[arg-type]


def projection(partial: Trajectory, duration: float) -> float:
    """The factor a partial trajectory's lengths are projected to the trial's end by."""
    return duration / partial.duration


def hopeless(
    partial: Trajectory, duration: float, directions: tuple[float, ...], thresholds: tuple[float, ...]
) -> bool:
    """Whether the trial, projected to its end, stays below the thresholds for every direction."""
    factor = projection(partial, duration)
    return all(score(partial, d).fitness * factor < t for d, t in zip(directions, thresholds, strict=True))


def projected(fields: dict, factor: float) -> dict:
    """A partial evaluation's store columns projected to the end (angles and speed are the same)."""
    return {k: v * factor if k in PROJECTED else v for k, v in fields.items()}
