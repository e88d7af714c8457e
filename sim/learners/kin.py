"""kin: turbo that starts from the gaits of other bodies that share parts with this one.

A newborn body is a combination of its parents' parts (`core.body_generator`), and the suite's bodies are kin too
(babyB's ten hinges all sit where spider13's do, babyC shares 15 of its 16 with gecko17). A gait is transplanted by
those shared parts: an oscillator whose hinge has the same grid cell and joint axis in both bodies takes the source
gait's weight, a coupling between two such oscillators its coupling weight, and the rest is 0 (a still hinge, no
coupling). The bank (`kin_gaits.json`, `scripts/kin_bank.py`) holds the learning table's best gait of every suite
body and direction; the gaits of a body with this one's fingerprint are left out, so a suite body learns from the
other eight only (leave one body out) and a new body from all nine.

Why this and not a prior in weight space: the best gaits of two runs of the same body and direction correlate at
0.15 in the median (500 pairs of the learning table): many different weights walk, so a mean or a warm start in
weight space carries little. Transplants carry a gait whole. Measured leaving each body out (docs/learning.md,
"kin"): its 5-20 transplants, each trial scored for all five directions, give a best gait of median 1.33 over the
45 cases, where turbo's after 100 trials of its own is 1.36.

The transplants with at least MIN_SHARE of this body's oscillators in common, most shared first (then the source's
fitness), make the initial design of turbo (`initial_samples` of them, topped up by its Latin hypercube if fewer);
from there it is turbo unchanged (`turbo`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...core.controller import MAX_WEIGHT
from ...core.errors import FileFormatError
from ...core.topology import Topology
from .turbo import TrustRegionBO

BANK = Path(__file__).with_name("kin_gaits.json")
SCHEMA, VERSION = "robotctl/kin-gaits", 1
MIN_SHARE = 0.5  # of the body's oscillators a source must share for its gaits to be tried


@dataclass(frozen=True)
class BankGait:
    body: str
    fingerprint: str
    direction: float
    fitness: float
    oscillators: tuple[tuple[tuple[int, int], tuple[int, int, int]], ...]  # (cell, joint axis) in weight order
    couplings: tuple[tuple[int, int], ...]
    weights: tuple[float, ...]


def load_bank(path: Path = BANK) -> list[BankGait]:
    data = json.loads(path.read_text())
    if data.get("schema") != SCHEMA or data.get("version") != VERSION:
        raise FileFormatError(f"{path}: expected a {SCHEMA} file of version {VERSION}; rebuild it: scripts/kin_bank.py")
    return [
        BankGait(
            g["body"],
            g["fingerprint"],
            float(g["direction"]),
            float(g["fitness"]),
            tuple((tuple(cell), tuple(axis)) for cell, axis in g["oscillators"]),
            tuple(tuple(c) for c in g["couplings"]),
            tuple(float(w) for w in g["weights"]),
        )
        for g in data["gaits"]
    ]


def transplant(gait: BankGait, topology: Topology) -> tuple[np.ndarray, float]:
    """The gait's weights on `topology` by shared (cell, axis), and the share of its oscillators that found one."""
    where = {part: i for i, part in enumerate(gait.oscillators)}
    source = [where.get((o.cell, o.axis)) for o in topology.oscillators]
    n, weights = len(topology.oscillators), np.zeros(topology.n_weights)
    for i, j in enumerate(source):
        if j is not None:
            weights[i] = gait.weights[j]
    couplings = {pair: k for k, pair in enumerate(gait.couplings)}
    for k, (a, b) in enumerate(topology.couplings):
        i, j = source[a], source[b]
        if i is not None and j is not None and (min(i, j), max(i, j)) in couplings:
            w = gait.weights[len(gait.oscillators) + couplings[(min(i, j), max(i, j))]]
            weights[n + k] = w if i < j else -w  # the source's x_j -> x_i is minus its x_i -> x_j
    return weights, sum(j is not None for j in source) / n


def kin_design(topology: Topology, count: int, bank: list[BankGait] | None = None) -> np.ndarray:
    """Up to `count` transplants onto `topology` as unit-cube points, most shared first; none from its own body."""
    tried = []
    for gait in load_bank() if bank is None else bank:
        if gait.fingerprint == topology.fingerprint:
            continue
        weights, share = transplant(gait, topology)
        if share >= MIN_SHARE:
            tried.append((-share, -gait.fitness, gait.body, gait.direction, weights))
    tried.sort(key=lambda t: t[:4])
    points = [(w / MAX_WEIGHT + 1.0) / 2.0 for *_, w in tried[:count]]
    return np.array(points).reshape(len(points), topology.n_weights)


class Kin(TrustRegionBO):
    name = "kin"
