"""The robot's servo calibration: loaded at start, checked for every hinge against its servo's mapping, stored
atomically with the time it was written (ISO UTC).

A stored file that fails the checks never stops robotd: it starts uncalibrated, says why (`error`, shown by
`hello` and `status`) and refuses trials until a good calibration is set."""

from __future__ import annotations

import json
import logging
import time
from datetime import UTC, datetime
from pathlib import Path

from ..core.contract import Calibration
from ..core.errors import CommandError, ConfigError, RobotctlError
from ..core.files import write_atomic
from ..core.pulses import ServoCalibration, ServoMapping
from ..core.schema import dump, load

log = logging.getLogger("robotd")


class CalibrationStore:
    def __init__(
        self, path: Path, hinges: list[str], mappings: tuple[ServoMapping, ...], body: str, robot: str
    ) -> None:
        self.path, self.hinges, self.mappings = path, hinges, mappings
        self.servos = [ServoCalibration()] * len(hinges)
        self.written_at: str | None = None
        self.error: str | None = None
        if path.exists():
            try:
                stored = load(Calibration, json.loads(path.read_text()), str(path), CommandError)
                self.servos = self.checked(stored)
                self.written_at = stored.written_at or _iso_utc(path.stat().st_mtime)
            except (ValueError, OSError) as exc:  # not JSON, a CommandError or an unreadable file
                self.error = (
                    f"{path}: not a usable calibration for body {body}: {exc}; set a new one (robotctl calibrate "
                    f"servos {robot}) or delete the file"
                )
                log.error("%s", self.error)

    @property
    def calibrated(self) -> bool:
        return self.written_at is not None

    def checked(self, calibration: Calibration) -> list[ServoCalibration]:
        """Every hinge's calibration, in hinge order, each one a servo with its mapping can follow."""
        if set(calibration.servos) != set(self.hinges):
            raise CommandError(f"'calibration.servos' must give every hinge, and only those: {', '.join(self.hinges)}")
        for hinge, mapping in zip(self.hinges, self.mappings):
            try:
                calibration.servos[hinge].check(mapping)
            except ConfigError as exc:
                raise CommandError(f"hinge {hinge}: {exc}") from None
        return [calibration.servos[h] for h in self.hinges]

    def set(self, calibration: Calibration) -> str:
        """Check and store a new calibration; when it was written."""
        try:
            servos = self.checked(calibration)
        except RobotctlError as exc:
            raise CommandError(f"set_calibration: {exc}") from None
        written_at = _iso_utc(time.time())
        write_atomic(self.path, json.dumps(dump(self.document(servos, written_at)), indent=2).encode())
        self.servos, self.written_at, self.error = servos, written_at, None
        return written_at

    def document(self, servos: list[ServoCalibration] | None = None, written_at: str | None = None) -> Calibration:
        """The calibration in force (or `servos`), as stored and as `get_calibration` shows it."""
        if servos is None:
            servos, written_at = self.servos, self.written_at
        return Calibration(dict(zip(self.hinges, servos)), written_at)


def _iso_utc(seconds: float) -> str:
    return datetime.fromtimestamp(seconds, UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
