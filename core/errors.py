"""Every error the toolkit raises on purpose, in one hierarchy (gpiozero's `exc` module is the model).

`RobotctlError` is a problem a person can act on - a bad file, a robot that refuses, a link that is down,
physics that broke - and the command line prints it as one line. Anything else that escapes is a bug and
keeps its traceback. Each class also derives from the built-in exception it refines, so callers that catch
`ValueError` or `OSError` keep working.
"""

from __future__ import annotations


class RobotctlError(Exception):
    """A problem with the input or the world, not with the program: reported in one line."""


# --- files that cannot be used: each message names the file, the field (or table and key) and the value ---


class FileFormatError(RobotctlError, ValueError):
    """A file (or text) that cannot be used."""


class BodyError(FileFormatError):
    """A body file, naming the module and field at fault."""


class ModuleSpecError(FileFormatError):
    """A module-set name or the module specification file."""


class ControllerError(FileFormatError):
    """A controller file, naming the field at fault."""


class TrajectoryError(FileFormatError):
    """A trajectory file, naming the row and column."""


class ConfigError(FileFormatError):
    """The robot's configuration (robotd.toml) or its stored state."""


class RegistryError(FileFormatError):
    """The robot registry (robots.toml) or one of its entries."""


class ArenaError(FileFormatError):
    """The arena file or its camera pose."""


class CameraError(FileFormatError):
    """A camera file (intrinsics)."""


class GridError(FileFormatError):
    """An experiment grid file or its flags."""


class SettingsError(RobotctlError, ValueError):
    """A setting given on the command line or to the library: a learner and its settings, a budget, a name."""


class OutputError(RobotctlError, OSError):
    """An output file that cannot be written."""


# --- the robot and its link ---------------------------------------------------------------------------


class CommandError(RobotctlError, ValueError):
    """A request the robot cannot carry out; its message goes back to the host."""


class LinkError(RobotctlError, OSError):
    """The link cannot be opened, was lost, or the robot does not answer; names the URL and what to check."""


class NoReply(LinkError):
    """No good reply within the timeout, after any retries: the request may or may not have been carried out."""


class RobotRefused(RobotctlError, RuntimeError):
    """The robot answered `ok: false`; `error` is its own explanation."""

    def __init__(self, message: str, error: str) -> None:
        super().__init__(message)
        self.error = error


# --- simulation and learning ----------------------------------------------------------------------------


class SimulationError(RobotctlError, RuntimeError):
    """The physics broke (NaN, the robot flew off or fell through the floor): never a valid result."""


class ReplayMismatch(RobotctlError, RuntimeError):
    """A resumed run's learner did not propose what the stored run evaluated."""


class RunChanged(ReplayMismatch):
    """A run's stored evaluations were made under another identity than the one resuming it (or a worker's)."""


class StoreError(RobotctlError, OSError):
    """The experiment database cannot be used."""


# --- cameras, tracking, calibration and real trials ----------------------------------------------------------


class CaptureError(RobotctlError, OSError):
    """A camera or video that cannot be opened or read."""


class TrackingError(RobotctlError, ValueError):
    """The markers cannot be found or a trial's track cannot be scored."""


class TrialError(RobotctlError, ValueError):
    """A real trial that cannot be run or recorded."""


class CalibrationError(RobotctlError, ValueError):
    """A camera calibration that cannot be made or trusted."""


class MarkerError(RobotctlError, ValueError):
    """Printable marker sheets that cannot be laid out."""


class WizardAborted(RobotctlError, RuntimeError):
    """The servo wizard was quit or lost the robot: nothing was written."""
