"""From a body to its CPG network: oscillators, neighbour couplings, the weight layout and the fingerprint.

Oscillator i belongs to the i-th hinge in the body's hinge order (see `body`) and drives that hinge's joint
axis (see `frames`). Two oscillators are coupled
when their hinges' grid cells satisfy |dx| + |dy| == 2 (two cells straight, or one diagonal), the paper's
neighbour rule that reproduces its Table 2.

Weight layout (the order of the flat weight vector everywhere: controller files, learners, the CLI):
  index 0 .. n-1          w_xy of oscillator i (x_i -> y_i; w_yx = -w_xy)
  index n .. n+m-1        w_ij of coupling k = (i, j), i < j, couplings sorted by (i, j)
                          (x_i -> x_j; w_ji = -w_ij)
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from itertools import combinations

from .body import Body
from .frames import joint_axes


@dataclass(frozen=True)
class Oscillator:
    hinge_id: str
    cell: tuple[int, int]
    output: int  # servo output index = position in the hinge order
    axis: tuple[int, int, int]  # the hinge's joint axis in the core frame (neutral pose)


@dataclass(frozen=True)
class Topology:
    body_name: str
    oscillators: tuple[Oscillator, ...]
    couplings: tuple[tuple[int, int], ...]

    @property
    def n_weights(self) -> int:
        return len(self.oscillators) + len(self.couplings)

    @property
    def fingerprint(self) -> str:
        """A hash of everything a controller's meaning depends on: hinge ids in output order, their cells and
        joint axes, the couplings. Two bodies a controller would move differently never share one."""
        canonical = json.dumps(
            {
                "oscillators": [[o.hinge_id, list(o.cell), list(o.axis)] for o in self.oscillators],
                "couplings": [list(c) for c in self.couplings],
            },
            separators=(",", ":"),
        )
        return "sha256:" + hashlib.sha256(canonical.encode()).hexdigest()[:16]

    def weight_names(self) -> list[str]:
        names = [f"osc:{o.hinge_id}" for o in self.oscillators]
        ids = [o.hinge_id for o in self.oscillators]
        names += [f"coupling:{ids[i]}->{ids[j]}" for i, j in self.couplings]
        return names

    def weight_coordinates(self) -> list[tuple[int, int, int, int, int, int]]:
        """Each weight's 6-D substrate coordinate (source x, y, z, target x, y, z) for HyperNEAT.

        z is 1 for an x-neuron and -1 for a y-neuron (paper section 3.2).
        """
        coords = [(*o.cell, 1, *o.cell, -1) for o in self.oscillators]
        coords += [(*self.oscillators[i].cell, 1, *self.oscillators[j].cell, 1) for i, j in self.couplings]
        return coords


def topology(body: Body) -> Topology:
    oscillators = tuple(
        Oscillator(h.id, h.cell, i, axis) for i, (h, axis) in enumerate(zip(body.hinges, joint_axes(body)))
    )
    couplings = tuple(
        (a.output, b.output)
        for a, b in combinations(oscillators, 2)
        if abs(a.cell[0] - b.cell[0]) + abs(a.cell[1] - b.cell[1]) == 2
    )
    return Topology(body.name, oscillators, couplings)
