"""The controller file: what learning writes, the simulator runs and the robot's daemon executes.

JSON, schema "robotctl/controller" version 3 (docs/file-formats.md); version 2 added each oscillator's joint
axis to the file and its fingerprint, version 3 the steering gains (`core.steering`): a file without them is
written as version 2, which every robotd that reads version 2 still takes. Loading validates every field and
names the one at fault; a file always carries its CPG topology and a fingerprint of it, so it can be
checked against a body without trusting its name.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import InitVar, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .cpg import Cpg
from .errors import ControllerError
from .files import read_text
from .schema import dump, load, rule, schema
from .steering import Steering
from .topology import Oscillator, Topology

SCHEMA = "robotctl/controller"
VERSION = 3
READ_VERSIONS = (2, 3)
MAX_WEIGHT = 1.5  # learners map the unit cube to [-1.5, 1.5], as in the paper's robot files
DEFAULT_RATE_HZ = 50.0
MAX_AMPLITUDE_RAD = math.pi / 2


@dataclass
class Controller:
    topology: Topology
    weights: np.ndarray
    direction_deg: float
    amplitude_rad: float
    rate_hz: float = DEFAULT_RATE_HZ
    provenance: dict[str, Any] = field(default_factory=dict)
    steering: Steering | None = None  # the gains that let a closed loop steer this gait
    source: InitVar[str] = "controller"  # named in validation errors

    def __post_init__(self, source: str) -> None:
        self.weights = np.asarray(self.weights, dtype=float)
        _validate(self, source)

    @property
    def body_name(self) -> str:
        return self.topology.body_name

    @property
    def fingerprint(self) -> str:
        return self.topology.fingerprint

    @property
    def weights_sha256(self) -> str:
        """How robotd lists a stored controller's weights: the host compares it with a file's."""
        return hashlib.sha256(json.dumps([float(w) for w in self.weights]).encode()).hexdigest()[:16]

    def cpg(self) -> Cpg:
        return Cpg.from_weights(
            len(self.topology.oscillators), self.topology.couplings, self.weights, self.amplitude_rad
        )

    def check_body(self, body_topology: Topology, source: str = "controller") -> None:
        """Refuse to drive a body whose CPG topology differs from the one these weights were made for."""
        if body_topology.fingerprint != self.fingerprint:
            raise ControllerError(
                f"{source}: field 'body.fingerprint': {self.fingerprint} was made for body {self.body_name!r} "
                f"({len(self.topology.oscillators)} oscillators, {len(self.topology.couplings)} couplings), but "
                f"body {body_topology.body_name!r} has {body_topology.fingerprint} "
                f"({len(body_topology.oscillators)} oscillators, {len(body_topology.couplings)} couplings)"
            )

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema": SCHEMA,
            "version": 2 if self.steering is None else VERSION,
            "body": {"name": self.body_name, "fingerprint": self.fingerprint},
            "oscillators": [
                {"hinge": o.hinge_id, "cell": list(o.cell), "axis": list(o.axis), "output": o.output}
                for o in self.topology.oscillators
            ],
            "couplings": [list(c) for c in self.topology.couplings],
            "weights": [float(w) for w in self.weights],
            "control_rate_hz": self.rate_hz,
            "output": {"function": "tanh", "amplitude_rad": self.amplitude_rad},
            "direction_deg": self.direction_deg,
            "provenance": self.provenance,
            **({} if self.steering is None else {"steering": dump(self.steering)}),
        }

    def dumps(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.dumps())


def load_controller(path: str | Path) -> Controller:
    return parse_controller(read_text(path, ControllerError, "controller file"), source=str(path))


@dataclass(frozen=True)
class _BodyRef:
    name: str
    fingerprint: str


@schema
class _OscillatorEntry:
    hinge: str
    cell: tuple[int, int]
    axis: tuple[int, int, int] = rule("a unit axis such as [1, 0, 0]", lambda axis: sorted(map(abs, axis)) == [0, 0, 1])
    output: int = rule("the oscillator's index (outputs are numbered in order)")


@dataclass(frozen=True)
class _Output:
    function: Literal["tanh"]
    amplitude_rad: float


@schema
class ControllerFile:
    """The file as written (its values' ranges are `Controller`'s, checked once it is built)."""

    schema: Literal["robotctl/controller"]
    version: int = rule(f"version {' or '.join(map(str, READ_VERSIONS))}", lambda v: v in READ_VERSIONS)
    body: _BodyRef
    oscillators: tuple[_OscillatorEntry, ...]
    couplings: tuple[tuple[int, int], ...]
    weights: tuple[float, ...]
    control_rate_hz: float
    output: _Output
    direction_deg: float
    provenance: dict[str, Any] = field(default_factory=dict)  # free-form: who made the file, and how
    steering: Steering | None = None  # version 3


def parse_controller(text: str, source: str = "<string>") -> Controller:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ControllerError(f"{source}: not valid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}") from None
    if isinstance(data, dict) and data.get("version") == 1:
        raise ControllerError(
            f"{source}: field 'version': a version 1 file, whose fingerprint does not cover the joint axes; this "
            f"toolkit reads versions 2 and 3: learn the controller again, or rebuild it with `robotctl controller`"
        )
    file = load(ControllerFile, data, source, ControllerError)
    if file.version == 2 and file.steering is not None:
        raise ControllerError(f"{source}: field 'steering': version 2 files have none; make the file version 3")
    for i, entry in enumerate(file.oscillators):
        if entry.output != i:
            raise ControllerError(
                f"{source}: field 'oscillators[{i}].output': expected {i} (outputs are numbered in order), got "
                f"{entry.output}"
            )
    for k, pair in enumerate(file.couplings):
        if not 0 <= pair[0] < pair[1] < len(file.oscillators):
            raise ControllerError(
                f"{source}: field 'couplings[{k}]': {list(pair)} must be indices i < j below {len(file.oscillators)}"
            )
    oscillators = tuple(Oscillator(e.hinge, e.cell, e.output, e.axis) for e in file.oscillators)
    topology = Topology(file.body.name, oscillators, file.couplings)
    if file.body.fingerprint != topology.fingerprint:
        raise ControllerError(
            f"{source}: field 'body.fingerprint': {file.body.fingerprint!r} does not match the file's own "
            f"oscillators and couplings ({topology.fingerprint}); the file was edited or corrupted"
        )
    return Controller(
        topology,
        np.asarray(file.weights, dtype=float),
        file.direction_deg,
        file.output.amplitude_rad,
        file.control_rate_hz,
        file.provenance,
        file.steering,
        source,
    )


def _validate(c: Controller, source: str) -> None:
    expected = c.topology.n_weights
    if c.weights.shape != (expected,):
        raise ControllerError(
            f"{source}: field 'weights': expected {expected} weights ({len(c.topology.oscillators)} oscillators + "
            f"{len(c.topology.couplings)} couplings), got {c.weights.size}"
        )
    for i, w in enumerate(c.weights):
        if not math.isfinite(w):
            raise ControllerError(f"{source}: field 'weights[{i}]': {w} is not a finite number")
        if abs(w) > MAX_WEIGHT:
            raise ControllerError(
                f"{source}: field 'weights[{i}]': {w} is outside the allowed range [-{MAX_WEIGHT}, {MAX_WEIGHT}]"
            )
    if not (math.isfinite(c.direction_deg) and -180.0 <= c.direction_deg <= 180.0):
        raise ControllerError(
            f"{source}: field 'direction_deg': {c.direction_deg} is not an angle in [-180, 180] degrees"
        )
    if not (math.isfinite(c.amplitude_rad) and 0.0 < c.amplitude_rad <= MAX_AMPLITUDE_RAD):
        raise ControllerError(
            f"{source}: field 'output.amplitude_rad': {c.amplitude_rad} is not in (0, {MAX_AMPLITUDE_RAD:.4f}]"
        )
    if not (math.isfinite(c.rate_hz) and 1.0 <= c.rate_hz <= 1000.0):
        raise ControllerError(f"{source}: field 'control_rate_hz': {c.rate_hz} is not in [1, 1000] Hz")
    if c.steering is not None and len(c.steering.gains) != len(c.topology.oscillators):
        raise ControllerError(
            f"{source}: field 'steering.gains': expected {len(c.topology.oscillators)} gains (one per oscillator), "
            f"got {len(c.steering.gains)}"
        )
