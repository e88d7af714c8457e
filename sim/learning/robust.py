"""Robust learning: each candidate judged on several robots as built (`sim.as_built`) instead of the nominal one.

The robots are those a lab builds and calibrates: drawn from a gap as the servo wizard leaves it
(`Gap.after_wizard`: residual neutral errors, the servo model, friction and mass spreads). A run draws its
`robots` once, from its seed, and judges every candidate on the same ones: common random numbers, so two
candidates differ by what they are, not by the luck of their draws, and a candidate's value is a deterministic
function of it (a run replays and resumes like a nominal one); their friction is stratified (`Robust.draw`).
What a candidate is told and stored is the `aggregate` of its robots' scores: the mean, or the worst one (`min`)
for learners told fitnesses; learners told outcomes (turbo) are told the mean outcome, the mean robot's
displacement, which scores every direction.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

from ...core.body import Body
from ...core.errors import SettingsError
from ...core.geometry import build_geometry
from ...core.modules import load_module_set
from ..as_built import AsBuilt, Gap, load_gap

AGGREGATES = ("mean", "min")
STREAM = (
    2612  # the robots' random stream, apart from the lab's ([seed, robot]): a learner must not meet the lab's robots
)
AFTER_WIZARD = Gap().after_wizard()  # the lab's default gap, calibrated
DEFAULT_ROBOTS = (
    2  # the most whose evaluations stay within 3x a nominal run's CPU (docs/learning.md, "Robust learning")
)


@dataclass(frozen=True)
class Robust:
    robots: int = DEFAULT_ROBOTS
    gap: Gap = AFTER_WIZARD
    aggregate: str = "mean"

    def __post_init__(self) -> None:
        if not isinstance(self.robots, int) or isinstance(self.robots, bool) or self.robots < 1:
            raise SettingsError(
                f"robots = {self.robots!r}: expected a whole number of robots as built per candidate, at least 1"
            )
        if self.aggregate not in AGGREGATES:
            raise SettingsError(f"aggregate {self.aggregate!r}: expected one of {', '.join(AGGREGATES)}")

    @classmethod
    def named(cls, robots: int = DEFAULT_ROBOTS, gap: str = "default", aggregate: str = "mean") -> Robust:
        """From the options as typed: the gap's name or file, the robots as the servo wizard leaves them."""
        if not isinstance(gap, str):
            raise SettingsError(f"gap = {gap!r}: expected 'default', 'none' or a gap file's path")
        return cls(robots, load_gap(gap).after_wizard(), aggregate)

    def config(self) -> dict:
        """As a run's configuration records it (so its id): the gap by its values, not by its file's name."""
        return {"robots": self.robots, "gap": asdict(self.gap), "aggregate": self.aggregate}

    def draw(self, body: Body, modules: str | None, seed: int) -> tuple[AsBuilt, ...]:
        """The run's robots: the same for the same seed, other ones for another. Their friction, the widest
        spread of a robot as built, is stratified: robot k's is the middle of the k-th of `robots` equal parts
        of the gap's range (two robots: the spec's times 0.9 and 1.1 on the default gap), so that a run's few
        robots cannot all fall on one side of the spec."""
        servos, links = len(body.hinges), len(build_geometry(body, load_module_set(modules)).links)
        robots, spread = [], self.gap.friction_spread
        for k in range(self.robots):
            robot = AsBuilt.draw(servos, links, self.gap, [STREAM, seed, k])
            share = (k + 0.5) / self.robots
            robots.append(replace(robot, truth=replace(robot.truth, friction_scale=1 - spread + 2 * spread * share)))
        return tuple(robots)


def combine(rows: list[dict], aggregate: str) -> dict:
    """One candidate's robots' scores (rows of the store's columns) as one: the mean of each column, or the row
    of the worst robot; the start heading is the first robot's (a mean of angles could wrap)."""
    if aggregate == "min":
        return min(rows, key=lambda row: row["fitness"])
    return {key: rows[0][key] if key == "heading" else sum(row[key] for row in rows) / len(rows) for key in rows[0]}
