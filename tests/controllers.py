"""A valid controller for tests that need one: uniform random weights in the learners' range, for a body."""

from __future__ import annotations

import numpy as np
from robotctl.core.body import load_body
from robotctl.core.controller import Controller
from robotctl.core.modules import load_module_set
from robotctl.core.topology import topology


def random_controller(body: str = "spider9", seed: int = 1, direction: float = -20.0, modules: str | None = None,
                      provenance: dict | None = None) -> Controller:
    topo = topology(load_body(body))
    weights = np.random.default_rng(seed).uniform(-1.5, 1.5, topo.n_weights)
    return Controller(topo, weights, direction, load_module_set(modules).hinge.range_rad, provenance=provenance or {})
