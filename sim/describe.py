"""Plain-data summaries of bodies for people and scripts (`robotctl robots`, `robotctl inspect --json`)."""

from __future__ import annotations

from ..core.body import Body
from ..core.geometry import build_geometry
from ..core.modules import load_module_set
from ..core.topology import topology

INSPECT_SCHEMA = "robotctl/inspect"
INSPECT_VERSION = 1


def body_summary(body: Body, module_set: str | None = None) -> dict:
    """One row of `robotctl robots`."""
    topo = topology(body)
    geometry = build_geometry(body, load_module_set(module_set))
    return {
        "name": body.name,
        "bricks": len(body.bricks),
        "hinges": len(topo.oscillators),
        "couplings": len(topo.couplings),
        "weights": topo.n_weights,
        "mass_kg": round(geometry.mass, 6),
    }


def inspect_body(body: Body, module_set: str | None = None) -> dict:
    """Everything about a body that its CPG and simulator use; a stable, versioned object (README)."""
    topo = topology(body)
    geometry = build_geometry(body, load_module_set(module_set))
    kinds = geometry.joint_kinds()
    return {
        "schema": INSPECT_SCHEMA,
        "version": INSPECT_VERSION,
        "name": body.name,
        "source": body.source,
        "module_set": geometry.modules.name,
        "fingerprint": topo.fingerprint,
        "mass_kg": round(geometry.mass, 6),
        "counts": {
            "modules": len(body.modules),
            "bricks": len(body.bricks),
            "hinges": len(topo.oscillators),
            "couplings": len(topo.couplings),
            "weights": topo.n_weights,
        },
        "modules": [
            {
                "id": m.id,
                "type": m.type_name,
                "parent": m.parent,
                "slot": m.slot,
                "orientation": m.orientation,
                "cell": list(m.cell),
            }
            for m in body.modules
        ],
        "hinges": [
            {"index": o.output, "id": o.hinge_id, "cell": list(o.cell), "joint": kinds[o.hinge_id]}
            for o in topo.oscillators
        ],
        "couplings": [
            {"index": k, "oscillators": [i, j], "hinges": [topo.oscillators[i].hinge_id, topo.oscillators[j].hinge_id]}
            for k, (i, j) in enumerate(topo.couplings)
        ],
        "weights": [
            {"index": k, "name": name, "coordinate": list(coord)}
            for k, (name, coord) in enumerate(zip(topo.weight_names(), topo.weight_coordinates()))
        ],
    }
