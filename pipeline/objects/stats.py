"""Figures of merit of one dataset deformation (what `fmgrasp objects stats` prints).

They restate, as numbers, the dataset's promises (docs/architecture.md, "Dataset"): watertight single
component without self-intersection, large non-rigid deformation (displacement after
the best rigid alignment to the model), parts apart, resting stably.
"""

from __future__ import annotations

import itertools

import numpy as np

from pipeline.objects import validate

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1


def deformation_stats(instance, model, *, same_vertices: bool = True) -> dict:
    """instance, model : ObjectInstance of one deformation and of deformation 0.

    same_vertices : vertex i is the same material point in both (the dataset; an imported
                    object whose files share a vertex order); without it there is no
                    displacement to measure ("displacement_pct" None)."""
    v, f = instance.mesh.vertices, instance.mesh.faces
    v0 = model.mesh.vertices
    diag0 = float(np.linalg.norm(v0.max(0) - v0.min(0)))
    named = instance.part_names[1:]
    gaps = [
        validate.min_distance(v[instance.part_mask(a)], v[instance.part_mask(b)])
        for a, b in itertools.combinations(named, 2)
    ]
    return {
        "object": instance.name,
        "deformation": instance.deformation,
        "vertices": int(len(v)),
        "faces": int(len(f)),
        "extent_mm": [round(float(e) * 1000, 1) for e in v.max(0) - v.min(0)],
        "displacement_pct": round(100 * validate.rigid_residual(v0, v) / diag0, 2) if same_vertices else None,
        "watertight": validate.edge_manifold_report(f)["watertight"],
        "components": validate.n_components(len(v), f),
        "self_intersections": int(len(validate.self_intersections(v, f))),
        "min_part_gap_mm": round(min(gaps) * 1000, 1) if gaps else None,
        "support_margin_mm": round(validate.support_margin(v, f) * 1000, 1),
    }
