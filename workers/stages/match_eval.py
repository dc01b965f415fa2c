"""match_eval: a correspondence scored against ground truth (evaluation only).

Mean geodesic error of p2p_21 on the source, normalized by sqrt(area), and the region
accuracy of every named part (pipeline.match.metrics.score_map).
"""

from __future__ import annotations

import collections

import numpy as np

from pipeline.match.metrics import SourceGeodesics, score_map
from pipeline.params import NoParams
from workers.contract import Input, Stage
from workers.recent import recent
from workers.recording import log_match_error


#: Geodesic solvers (with their computed rows) of the last source meshes, by artifact key:
#: a job scores every target of a model against the same source, and the rows its
#: ground truth needs are mostly the same vertices - rebuilt per pair, they were most of
#: a cold Table I's 10 min of scoring. Content-addressed keys, so a hit is always right;
#: at most ~70 MB each (3000 x 3000 float64 rows).
_GEODESICS: "collections.OrderedDict[str, SourceGeodesics]" = collections.OrderedDict()
GEODESICS_KEPT = 4


def source_geodesics(mesh) -> SourceGeodesics:
    """The `SourceGeodesics` of mesh artifact `mesh`, built once per process."""
    return recent(_GEODESICS, mesh.key, lambda: SourceGeodesics(mesh.arrays["vertices"], mesh.arrays["faces"]),
                  GEODESICS_KEPT)[0]


def compute(inputs, p):
    corr, mesh_1, mesh_2 = inputs["match"], inputs["source_mesh"], inputs["target_mesh"]
    if not inputs.has_truth(mesh_2.meta.get("digest")):
        # an imported object whose files do not share a vertex order: nothing to score against
        return {"errors_2": np.full(len(corr.arrays["p2p_21"]), np.nan)}, {"mean_geodesic_error": None,
                                                                            "region_accuracy": {}}
    model = inputs.true_object(mesh_1.meta["object"], 0, mesh_1.meta.get("digest"))
    errors, accuracy = score_map(corr.arrays["p2p_12"], corr.arrays["p2p_21"], mesh_1.arrays["gt_template_index"],
                                 mesh_2.arrays["gt_template_index"], model, source_geodesics(mesh_1))
    return {"errors_2": errors}, {"mean_geodesic_error": float(errors.mean()), "region_accuracy": accuracy}


def summarize(artifact, inputs, p) -> dict:
    mesh_1, mesh_2 = inputs["source_mesh"], inputs["target_mesh"]
    return {**dict(artifact.meta), "object": mesh_1.meta["object"], "target": mesh_2.meta["object"],
            "deformation": mesh_2.meta["deformation"],
            "perception": mesh_2.meta["perception"],
            "n_vertices": [mesh_1.meta["n_vertices"], mesh_2.meta["n_vertices"]]}


def log(rec, artifact, inputs, ctx, hit: bool) -> None:
    if artifact.meta["mean_geodesic_error"] is None:
        return
    log_match_error(rec, ctx, inputs["source_mesh"], inputs["target_mesh"], artifact.arrays["errors_2"])


STAGE = Stage(name="match_eval", version=1, params=NoParams,
              inputs={"match": Input("correspondence"), "source_mesh": Input("mesh"), "target_mesh": Input("mesh")},
              produces="match_eval", compute=compute, summarize=summarize, log=log, limits=(600, 660))
