"""convex_parts: the collision shape of a dataset shape's simulated body (pipeline.sim.body),
in its object frame; seconds to compute, so computed once per shape."""

from __future__ import annotations

import time

from pipeline.objects import ObjectParams
from pipeline.sim import body
from workers.contract import Stage


def compute(inputs, p: ObjectParams):
    t = time.perf_counter()
    parts = body.convex_decomposition(inputs.true_object(p.object, p.deformation, p.digest).mesh)
    meta = {**p.to_dict(), "n_hulls": len(parts.hulls), "max_bulge": parts.max_bulge,
            "volume_ratio": parts.volume_ratio, "seconds": time.perf_counter() - t}
    return parts.to_arrays(), meta


def summarize(artifact, inputs, p) -> dict:
    return dict(artifact.meta)


STAGE = Stage(name="convex_parts", version=1, params=ObjectParams, inputs={}, produces="convex_parts",
              compute=compute, summarize=summarize, limits=(600, 660))
