"""The servo-bank interface every backend implements."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence


class ServoBank(ABC):
    """Pulse outputs for the hinges, in hinge order."""

    count: int

    @abstractmethod
    def write(self, pulses_us: Sequence[float]) -> None:
        """Set every servo's pulse width (microseconds) at once."""

    @abstractmethod
    def relax(self) -> None:
        """Stop all pulses: the servos go limp."""

    def close(self) -> None:
        self.relax()
