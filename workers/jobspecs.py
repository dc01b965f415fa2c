"""What each kind of job is, as a graph of stage nodes (docs/architecture.md, "Service").

A spec is the JSON a command builds (object, deformation, perception, ...); a builder
adds its nodes to a `Graph` and names the outputs the command prints. Every parameter is
checked by its stage's Params as the node is added, so bad input is refused before
anything runs.
"""

from __future__ import annotations

from typing import Any, Callable

from pipeline.errors import InvalidInputError
from workers.graph import Graph

PERCEPTIONS = ("scan", "groundtruth")


def _perception(spec: dict) -> str:
    p = spec.get("perception", "scan")
    if p not in PERCEPTIONS:
        raise InvalidInputError(f"unknown perception {p!r}; valid: {', '.join(PERCEPTIONS)}")
    return p


def shape_context(deformation: int, trial: int) -> dict:
    """The context of one shape: the source is deformation 0 (trial 0), a target any
    deformation in a trial (its seed)."""
    if deformation == 0:
        return {"role": "source", "deformation": 0, "trial": 0}
    return {"role": "target", "deformation": int(deformation), "trial": int(trial)}


def mesh_node(g: Graph, spec: dict, deformation: int, trial: int) -> str:
    """The mesh a job uses for one shape: scanned and meshed (`perception: scan`, the
    default) or the true surface remeshed (`groundtruth`).

    The source (deformation 0) is scanned once per job with seed 0 (nominal placement), a
    target with its trial's seed (placement on the table and depth noise). Ground-truth
    source and targets get different remesh seeds, so they are never one triangulation.
    """
    ctx = shape_context(deformation, trial)
    source = ctx["role"] == "source"
    if _perception(spec) == "groundtruth":
        return g.add("object_mesh", {"object": spec["object"], "deformation": int(deformation),
                                     "vertices": spec.get("vertices"), "remesh_seed": 0 if source else 1 + int(deformation)},
                     {}, ctx)
    if spec.get("vertices") is None:
        raise InvalidInputError("a scanned shape is always meshed to a vertex count: the template mesh "
                                "(vertices 0) needs perception groundtruth")
    scan = g.add("scan", {"object": spec["object"], "deformation": int(deformation),
                          "views": spec.get("views", 15), "seed": 0 if source else int(trial)}, {}, ctx)
    return g.add("mesh", {"vertices": spec["vertices"]}, {"scan": scan}, ctx)


def _trial(spec: dict) -> int:
    return 0 if int(spec["deformation"]) == 0 else int(spec.get("trial", 1))


def build_scan(g: Graph, spec: dict) -> None:
    """scan → mesh, for one object deformation and trial."""
    d = int(spec["deformation"])
    mesh = mesh_node(g, {**spec, "perception": "scan"}, d, _trial(spec))
    g.outputs = {"scan": g.nodes[mesh].inputs["scan"], "mesh": mesh}


def build_segments(g: Graph, spec: dict) -> None:
    """mesh → segment → region, for one object deformation (the model is a job's source,
    any other deformation one of its targets: the same mesh the job would use)."""
    d = int(spec["deformation"])
    ctx = shape_context(d, _trial(spec))
    mesh = mesh_node(g, spec, d, _trial(spec))
    seg = g.add("segment", {"clusters": spec.get("clusters", 7), "seed": spec.get("seed", 0)}, {"mesh": mesh}, ctx)
    g.outputs = {"mesh": mesh, "segment": seg}
    if spec.get("region") is not None:
        g.outputs["region"] = g.add("region", {"choice": spec["region"]}, {"segmentation": seg, "mesh": mesh}, ctx)


def build_match(g: Graph, spec: dict) -> None:
    """(source mesh [→ basis]) ‖ (target mesh [→ basis]) → match → match_eval."""
    method = spec.get("method", "fm")
    d, t = int(spec["deformation"]), int(spec.get("trial", 1))
    if d == 0:
        raise InvalidInputError("a match needs a target deformation 1-4 (deformation 0 is the source)")
    source, target = mesh_node(g, spec, 0, 0), mesh_node(g, spec, d, t)
    inputs = {"source_mesh": source, "target_mesh": target}
    if method == "fm":
        k = spec.get("k", 100)
        inputs["source_basis"] = g.add("basis", {"k": k}, {"mesh": source}, shape_context(0, 0))
        inputs["target_basis"] = g.add("basis", {"k": k}, {"mesh": target}, shape_context(d, t))
    ctx = {**shape_context(d, t), "method": method}
    match = g.add("match", {"method": method, "options": spec.get("params", {})}, inputs, ctx)
    score = g.add("match_eval", {}, {"match": match, "source_mesh": source, "target_mesh": target}, ctx)
    g.outputs = {"source_mesh": source, "target_mesh": target, "match": match, "match_eval": score,
                 **{name: inputs[name] for name in ("source_basis", "target_basis") if name in inputs}}


BUILDERS: dict[str, Callable[[Graph, dict], None]] = {
    "scan": build_scan,
    "segments": build_segments,
    "match": build_match,
}


def build(job_id: str, kind: str, spec: dict[str, Any]) -> Graph:
    if kind not in BUILDERS:
        raise InvalidInputError(f"unknown job kind {kind!r}; valid: {', '.join(BUILDERS)}")
    g = Graph(job_id, kind)
    BUILDERS[kind](g, spec)
    return g
