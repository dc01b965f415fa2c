"""basis: the Laplace–Beltrami basis of one mesh (pipeline.match), cached per mesh so
every pair that shape takes part in reuses it."""

from __future__ import annotations

import time

from pipeline import match as match_stage
from pipeline.match import BasisParams
from workers.contract import Input, Stage


def compute(inputs, p: BasisParams):
    mesh = inputs["mesh"]
    t = time.perf_counter()
    b = match_stage.compute_basis(mesh.arrays["vertices"], mesh.arrays["faces"], k=p.k)
    return b.to_arrays(), {"k": p.k, "n_vertices": int(len(b.mass)), "seconds": time.perf_counter() - t}


def summarize(artifact, inputs, p) -> dict:
    return {"k": artifact.meta["k"], "n_vertices": artifact.meta["n_vertices"],
            "seconds_computed": round(artifact.meta["seconds"], 4)}


STAGE = Stage(name="basis", version=1, params=BasisParams, inputs={"mesh": Input("mesh")}, produces="basis",
              compute=compute, summarize=summarize, limits=(300, 360))
