"""The controller file: what learning writes, the simulator runs and the robot's daemon executes.

JSON, schema "robotctl/controller" version 2 (docs/file-formats.md); version 2 added each oscillator's joint
axis to the file and its fingerprint. Loading validates every field and
names the one at fault; a file always carries its CPG topology and a fingerprint of it, so it can be
checked against a body without trusting its name.
"""

from __future__ import annotations

import json
import math
from dataclasses import InitVar, dataclass, field
from pathlib import Path

import numpy as np

from .cpg import Cpg
from .errors import ControllerError
from .files import read_text, refuse_unknown_keys
from .topology import Oscillator, Topology

SCHEMA = "robotctl/controller"
VERSION = 2
MAX_WEIGHT = 1.5  # learners map the unit cube to [-1.5, 1.5], as in the paper's robot files
DEFAULT_RATE_HZ = 50.0
MAX_AMPLITUDE_RAD = math.pi / 2
KEYS = ("schema", "version", "body", "oscillators", "couplings", "weights", "control_rate_hz", "output", "direction_deg",
        "provenance")  # `provenance` is free-form: who made the file, and how
BODY_KEYS = ("name", "fingerprint")
OSCILLATOR_KEYS = ("hinge", "cell", "axis", "output")
OUTPUT_KEYS = ("function", "amplitude_rad")


@dataclass
class Controller:
    topology: Topology
    weights: np.ndarray
    direction_deg: float
    amplitude_rad: float
    rate_hz: float = DEFAULT_RATE_HZ
    provenance: dict = field(default_factory=dict)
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

    def cpg(self) -> Cpg:
        return Cpg.from_weights(len(self.topology.oscillators), self.topology.couplings, self.weights, self.amplitude_rad)

    def check_body(self, body_topology: Topology, source: str = "controller") -> None:
        """Refuse to drive a body whose CPG topology differs from the one these weights were made for."""
        if body_topology.fingerprint != self.fingerprint:
            raise ControllerError(
                f"{source}: field 'body.fingerprint': {self.fingerprint} was made for body {self.body_name!r} "
                f"({len(self.topology.oscillators)} oscillators, {len(self.topology.couplings)} couplings), but body "
                f"{body_topology.body_name!r} has {body_topology.fingerprint} ({len(body_topology.oscillators)} oscillators, "
                f"{len(body_topology.couplings)} couplings)"
            )

    def to_dict(self) -> dict:
        return {
            "schema": SCHEMA,
            "version": VERSION,
            "body": {"name": self.body_name, "fingerprint": self.fingerprint},
            "oscillators": [
                {"hinge": o.hinge_id, "cell": list(o.cell), "axis": list(o.axis), "output": o.output} for o in self.topology.oscillators
            ],
            "couplings": [list(c) for c in self.topology.couplings],
            "weights": [float(w) for w in self.weights],
            "control_rate_hz": self.rate_hz,
            "output": {"function": "tanh", "amplitude_rad": self.amplitude_rad},
            "direction_deg": self.direction_deg,
            "provenance": self.provenance,
        }

    def dumps(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.dumps())


def load_controller(path: str | Path) -> Controller:
    return parse_controller(read_text(path, ControllerError, "controller file"), source=str(path))


def parse_controller(text: str, source: str = "<string>") -> Controller:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ControllerError(f"{source}: not valid JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}") from None
    if not isinstance(data, dict):
        raise ControllerError(f"{source}: expected a JSON object, got {type(data).__name__}")
    get = _Fields(data, source, "", KEYS)
    if get("schema", str) != SCHEMA:
        raise ControllerError(f"{source}: field 'schema': {data['schema']!r} is not {SCHEMA!r}")
    version = get("version", int)
    if version == 1:
        raise ControllerError(
            f"{source}: field 'version': a version 1 file, whose fingerprint does not cover the joint axes; this toolkit "
            f"reads version {VERSION}: learn the controller again, or rebuild it with `robotctl controller`"
        )
    if version != VERSION:
        raise ControllerError(f"{source}: field 'version': unknown schema version {version!r} (this toolkit reads version {VERSION})")
    body = _Fields(get("body", dict), source, "body.", BODY_KEYS)
    name, declared = body("name", str), body("fingerprint", str)
    oscillators = []
    for i, entry in enumerate(get("oscillators", list)):
        f = _Fields(entry, source, f"oscillators[{i}].", OSCILLATOR_KEYS)
        cell = f("cell", list)
        if len(cell) != 2 or not all(isinstance(c, int) and not isinstance(c, bool) for c in cell):
            raise ControllerError(f"{source}: field 'oscillators[{i}].cell': expected two integers, got {cell!r}")
        axis = f("axis", list)
        if not all(isinstance(a, int) and not isinstance(a, bool) for a in axis) or sorted(map(abs, axis)) != [0, 0, 1]:
            raise ControllerError(f"{source}: field 'oscillators[{i}].axis': expected a unit axis such as [1, 0, 0], got {axis!r}")
        output = f("output", int)
        if output != i:
            raise ControllerError(f"{source}: field 'oscillators[{i}].output': expected {i} (outputs are numbered in order), got {output!r}")
        oscillators.append(Oscillator(f("hinge", str), (cell[0], cell[1]), output, (axis[0], axis[1], axis[2])))
    couplings = []
    for k, pair in enumerate(get("couplings", list)):
        if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(v, int) and not isinstance(v, bool) for v in pair)):
            raise ControllerError(f"{source}: field 'couplings[{k}]': expected a pair of oscillator indices, got {pair!r}")
        if not 0 <= pair[0] < pair[1] < len(oscillators):
            raise ControllerError(f"{source}: field 'couplings[{k}]': {pair!r} must be indices i < j below {len(oscillators)}")
        couplings.append((pair[0], pair[1]))
    weights = get("weights", list)
    for i, w in enumerate(weights):
        if isinstance(w, bool) or not isinstance(w, (int, float)):
            raise ControllerError(f"{source}: field 'weights[{i}]': expected a number, got {w!r}")
    output = _Fields(get("output", dict), source, "output.", OUTPUT_KEYS)
    function = output("function", str)
    if function != "tanh":
        raise ControllerError(f"{source}: field 'output.function': {function!r} is not supported (expected 'tanh')")
    provenance = data.get("provenance", {})
    if not isinstance(provenance, dict):
        raise ControllerError(f"{source}: field 'provenance': expected an object, got {type(provenance).__name__}")
    topology = Topology(name, tuple(oscillators), tuple(couplings))
    if declared != topology.fingerprint:
        raise ControllerError(
            f"{source}: field 'body.fingerprint': {declared!r} does not match the file's own oscillators and couplings "
            f"({topology.fingerprint}); the file was edited or corrupted"
        )
    return Controller(
        topology=topology,
        weights=weights,
        direction_deg=float(get("direction_deg", (int, float))),
        amplitude_rad=float(output("amplitude_rad", (int, float))),
        rate_hz=float(get("control_rate_hz", (int, float))),
        provenance=provenance,
        source=source,
    )


class _Fields:
    """Typed access to a JSON object's fields, with errors that name the field; a key the format does not
    have is refused."""

    def __init__(self, data, source: str, prefix: str, known: tuple[str, ...]) -> None:
        where = f"{source}: field '{prefix.rstrip('.') or '<root>'}'"
        if not isinstance(data, dict):
            raise ControllerError(f"{where}: expected an object, got {data!r}")
        refuse_unknown_keys(data, known, where, ControllerError)
        self.data, self.source, self.prefix = data, source, prefix

    def __call__(self, key: str, kind):
        if key not in self.data:
            raise ControllerError(f"{self.source}: field '{self.prefix}{key}': missing")
        value = self.data[key]
        kinds = kind if isinstance(kind, tuple) else (kind,)
        if isinstance(value, bool) or not isinstance(value, kinds):
            expected = " or ".join(k.__name__ for k in kinds)
            raise ControllerError(f"{self.source}: field '{self.prefix}{key}': expected {expected}, got {value!r}")
        return value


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
            raise ControllerError(f"{source}: field 'weights[{i}]': {w} is outside the allowed range [-{MAX_WEIGHT}, {MAX_WEIGHT}]")
    if not (math.isfinite(c.direction_deg) and -180.0 <= c.direction_deg <= 180.0):
        raise ControllerError(f"{source}: field 'direction_deg': {c.direction_deg} is not an angle in [-180, 180] degrees")
    if not (math.isfinite(c.amplitude_rad) and 0.0 < c.amplitude_rad <= MAX_AMPLITUDE_RAD):
        raise ControllerError(f"{source}: field 'output.amplitude_rad': {c.amplitude_rad} is not in (0, {MAX_AMPLITUDE_RAD:.4f}]")
    if not (math.isfinite(c.rate_hz) and 1.0 <= c.rate_hz <= 1000.0):
        raise ControllerError(f"{source}: field 'control_rate_hz': {c.rate_hz} is not in [1, 1000] Hz")
