"""Whether the virtual lab kept the wall clock over a trial - its physics and its robotd; a trial during which
it did not is refused.

The lab's robot is driven by a real robotd on the wall clock. Physics that falls behind (a busy host) runs its
late steps at once and gives up any lag beyond `world.MAX_LAG_S`, and a robotd whose loop is late skips the
ticks it missed: the robot then walks differently from the same gait on a quiet host (gecko7's 20-s fitness
0.51 against 0.88, before the arena had its own process). A real robot has its own computer, so such a trial
measures the host, not the robot: it is refused, naming the late and lost time, never scored.
"""

from __future__ import annotations

import json
from pathlib import Path

from ...core.contract import TrialLog
from ...core.errors import TrialError
from .status import STATUS
from .world import LATE_S

LATE_FRACTION = (
    0.01  # of the trial's physics steps more than LATE_S behind, or of robotd's ticks missed: more refuses it
)


class LabTiming:
    """The lab's physics counters (its status.json, written every `status.STATUS_S`) when made, at the trial's
    start, and again at `check()`, at its end."""

    def __init__(self, lab: dict) -> None:
        self.path = Path(lab["folder"]) / STATUS
        self.start = self._physics()

    def _physics(self) -> dict:
        return json.loads(self.path.read_text())["physics"]

    def check(self, log: TrialLog) -> None:
        """`log`: robotd's log of the trial (its `ticks` and `overruns`, the ticks its loop missed)."""
        if log.overruns > LATE_FRACTION * max(log.ticks, 1):
            raise TrialError(
                f"trial refused: the virtual lab's robotd missed {log.overruns} of its {log.ticks} control ticks (this "
                f"host was too busy for it), so the robot did not walk as it would; it is not scored. Run trials on a "
                f"quieter host (or give the lab's processes a higher priority: docs/lab.md)"
            )
        end = self._physics()
        steps, late = end["steps"] - self.start["steps"], end["late_steps"] - self.start["late_steps"]
        dropped = end["dropped_s"] - self.start["dropped_s"]
        if dropped > 0 or late > LATE_FRACTION * max(steps, 1):
            raise TrialError(
                f"trial refused: the virtual lab's physics did not keep the wall clock during it ({late} of "
                f"{steps} steps more than {LATE_S:g} s late, {dropped:.2f} s given up), so the robot did not walk "
                "as it would; it is not scored. Run trials on a quieter host (or give the lab's arena a higher "
                "priority: docs/lab.md)"
            )
