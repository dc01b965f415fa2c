"""match: the correspondence between the source (shape 1) and the target (shape 2)
(pipeline.match: the paper's functional maps, or the CPD and ICP baselines).

Stores `p2p_12` (target vertex of each source vertex), `p2p_21` (source vertex of each
target vertex) and, for "fm", `C_12` (docs/architecture.md, "Conventions").
"""

from __future__ import annotations

from pipeline import match as match_stage
from pipeline.match import MatchParams
from workers.contract import Input, Stage
from workers.recording import log_match
from workers.threads import match_threads


def compute(inputs, p: MatchParams):
    mesh_1, mesh_2 = inputs["source_mesh"], inputs["target_mesh"]
    bases = {}
    if "source_basis" in inputs:  # read only on a miss
        bases["basis_1"] = match_stage.SpectralBasis.from_arrays(inputs["source_basis"].arrays)
    if "target_basis" in inputs:
        bases["basis_2"] = match_stage.SpectralBasis.from_arrays(inputs["target_basis"].arrays)
    c = match_stage.correspond(mesh_1.arrays["vertices"], mesh_1.arrays["faces"],
                               mesh_2.arrays["vertices"], mesh_2.arrays["faces"],
                               p.method, **bases, threads=match_threads(), **p.options)
    arrays = {"p2p_12": c.p2p_12, "p2p_21": c.p2p_21}
    if c.C_12 is not None:
        arrays["C_12"] = c.C_12
    return arrays, {"method": p.method, "params": c.params, "timings": c.timings}


def summarize(artifact, inputs, p) -> dict:
    return {"method": artifact.meta["method"], "params": artifact.meta["params"],
            "timings": artifact.meta["timings"]}


def log(rec, artifact, inputs, ctx, hit: bool) -> None:
    log_match(rec, ctx, inputs["source_mesh"], inputs["target_mesh"], artifact.arrays["p2p_21"])


STAGE = Stage(name="match", version=1, params=MatchParams,
              inputs={"source_mesh": Input("mesh"), "target_mesh": Input("mesh"),
                      "source_basis": Input("basis", optional=True), "target_basis": Input("basis", optional=True)},
              produces="correspondence", compute=compute, summarize=summarize, log=log, limits=(900, 960))
