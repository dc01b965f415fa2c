"""What each kind of job is, as a graph of stage nodes (docs/architecture.md, "Service").

A spec is the JSON a command builds (object, deformation, perception, ...); a builder
adds its nodes to a `Graph` and names the outputs the command prints. Every parameter is
checked by its stage's Params as the node is added, so bad input is refused before
anything runs.
"""

from __future__ import annotations

from typing import Any, Callable

from pipeline import objects
from pipeline.errors import InvalidInputError
from workers.graph import Graph

PERCEPTIONS = ("scan", "groundtruth")


def _perception(spec: dict) -> str:
    p = spec.get("perception", "scan")
    if p not in PERCEPTIONS:
        raise InvalidInputError(f"unknown perception {p!r}; valid: {', '.join(PERCEPTIONS)}")
    return p


def _object(spec: dict, deformation: int, target: bool = False) -> dict:
    """The object parameters of a shape: the name (a target's is `spec["target_object"]`
    when the job transfers to another object of the kind, e.g. a variant), and an
    imported object's digest for that deformation (`spec["digests"]`, filled in by the
    submitter from the catalogue)."""
    name = spec.get("target_object") or spec["object"] if target else spec["object"]
    out = {"object": name, "deformation": int(deformation)}
    digests = spec.get("digests")
    if digests is not None:
        if not isinstance(digests, list) or not 0 <= int(deformation) < len(digests):
            raise InvalidInputError(f"object {spec['object']} has no deformation {deformation} "
                                    f"(it has 0-{len(digests or []) - 1})")
        out["digest"] = digests[int(deformation)]
    return out


def shape_context(deformation: int, trial: int, slot: int = 0, object_: str | None = None,
                  target: bool | None = None) -> dict:
    """The context of one shape: the source is deformation 0 (trial 0), a target any
    deformation in a trial (its seed; deformation 0 too when the target is another
    object, `target` True); `slot` is its row in the recording's layout, and `object_`
    names the object in a job over several."""
    target = deformation != 0 if target is None else target
    ctx = {"role": "target", "deformation": int(deformation), "trial": int(trial)} if target else \
        {"role": "source", "deformation": 0, "trial": 0}
    ctx["slot"] = int(slot)
    if object_:
        ctx["object"] = object_
    return ctx


def mesh_node(g: Graph, spec: dict, deformation: int, trial: int, ctx: dict | None = None) -> str:
    """The mesh a job uses for one shape: scanned and meshed (`perception: scan`, the
    default) or the true surface remeshed (`groundtruth`).

    The source (deformation 0) is scanned once per job with seed 0 (nominal placement), a
    target with its trial's seed (placement on the table and depth noise). Ground-truth
    source and targets get different remesh seeds, so they are never one triangulation.
    """
    ctx = ctx or shape_context(deformation, trial)
    source = ctx["role"] == "source"
    if _perception(spec) == "groundtruth":
        return g.add("object_mesh", {**_object(spec, deformation, not source), "vertices": spec.get("vertices"),
                                     "remesh_seed": 0 if source else 1 + int(deformation),
                                     "placement_seed": 0 if source else int(trial)},
                     {}, ctx)
    if spec.get("vertices") is None:
        raise InvalidInputError("a scanned shape is always meshed to a vertex count: the template mesh "
                                "(vertices 0) needs perception groundtruth")
    scan = g.add("scan", {**_object(spec, deformation, not source), "views": spec.get("views", 15),
                          "seed": 0 if source else int(trial)}, {}, ctx)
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


def _check_targets(spec: dict, deformations: list[int]) -> None:
    """Targets are deformations 1-4 of the object, or any deformation (0 too) of another
    object of its kind (`target_object`, a variant)."""
    other = spec.get("target_object") not in (None, spec["object"])
    if not other and 0 in deformations:
        raise InvalidInputError("target deformations are 1-4 (deformation 0 is the source)")
    if other:
        if spec.get("digests") is not None:
            raise InvalidInputError("an imported object's targets are its own deformations (no --target)")
        if objects.base_object(spec["target_object"]) != objects.base_object(spec["object"]):
            raise InvalidInputError(f"target {spec['target_object']!r} is not an object of {spec['object']}'s kind "
                                    f"(its variants share its template, so the ground truth holds)")


def build_match(g: Graph, spec: dict) -> None:
    """(source mesh [→ basis]) ‖ (target mesh [→ basis]) → match → match_eval."""
    method = spec.get("method", "fm")
    d, t = int(spec["deformation"]), int(spec.get("trial", 1))
    _check_targets(spec, [d])
    tctx = shape_context(d, t, target=True)
    source, target = mesh_node(g, spec, 0, 0), mesh_node(g, spec, d, t, tctx)
    inputs = {"source_mesh": source, "target_mesh": target}
    if method == "fm":
        k = spec.get("k", 100)
        inputs["source_basis"] = g.add("basis", {"k": k}, {"mesh": source}, shape_context(0, 0))
        inputs["target_basis"] = g.add("basis", {"k": k}, {"mesh": target}, tctx)
    ctx = {**tctx, "method": method}
    match = g.add("match", {"method": method, "options": spec.get("params", {})}, inputs, ctx)
    score = g.add("match_eval", {}, {"match": match, "source_mesh": source, "target_mesh": target}, ctx)
    g.outputs = {"source_mesh": source, "target_mesh": target, "match": match, "match_eval": score,
                 **{name: inputs[name] for name in ("source_basis", "target_basis") if name in inputs}}


def add_object_trials(g: Graph, spec: dict) -> tuple[list[list], dict[str, list[str]]]:
    """The full job for one object: the source branch once (mesh → segment → region →
    plan [, basis]); per deformation its collision shape; per trial the target's mesh [and
    basis]; per method match → transfer → evaluate (and the map's score, for diagnosis).
    Returns the trial labels [object, deformation, method, trial] and, aligned with them,
    the keys of each trial's match, match_eval, transfer and evaluate nodes."""
    name, methods = spec["object"], list(spec.get("methods", ["fm"]))
    deformations, trials = list(spec.get("deformations", [1, 2, 3, 4])), int(spec.get("trials", 3))
    if not methods or not deformations or trials < 1:
        raise InvalidInputError("a run needs at least one method, one target deformation and one trial")
    _check_targets(spec, deformations)
    k = spec.get("k", 100)
    density = spec["density"] if spec.get("digests") else objects.object_info(name).density
    obj = name if spec.get("name_in_paths") else None
    ctx0 = shape_context(0, 0, g.next_slot("source"), obj)
    source = mesh_node(g, spec, 0, 0, ctx0)
    seg = g.add("segment", {"clusters": spec.get("clusters", 7), "seed": spec.get("seed", 0)}, {"mesh": source}, ctx0)
    region = g.add("region", {"choice": spec["region"]}, {"segmentation": seg, "mesh": source}, ctx0)
    grasps = g.add("plan", spec.get("plan", {}), {"mesh": source, "region": region}, ctx0)
    source_basis = g.add("basis", {"k": k}, {"mesh": source}, ctx0) if "fm" in methods else None
    labels: list[list] = []
    keys: dict[str, list[str]] = {"match": [], "match_eval": [], "transfer": [], "evaluate": []}
    for d in deformations:
        convex = g.add("convex_parts", _object({**spec, "object": name}, d, target=True), {},
                       shape_context(d, 1, 0, obj, target=True))
        for t in range(1, trials + 1):
            tctx = shape_context(d, t, g.next_slot("target"), obj, target=True)
            target = mesh_node(g, spec, d, t, tctx)
            target_basis = g.add("basis", {"k": k}, {"mesh": target}, tctx) if "fm" in methods else None
            for m in methods:
                mctx = {**tctx, "method": m, "slot": g.next_slot("method")}
                inputs = {"source_mesh": source, "target_mesh": target}
                if m == "fm":
                    inputs |= {"source_basis": source_basis, "target_basis": target_basis}
                match = g.add("match", {"method": m, "options": spec.get("match_options", {}).get(m, {})}, inputs, mctx)
                score = g.add("match_eval", {}, {"match": match, "source_mesh": source, "target_mesh": target}, mctx)
                moved = g.add("transfer", spec.get("transfer", {}), {"grasps": grasps, "source_mesh": source,
                                                                     "region": region, "target_mesh": target,
                                                                     "match": match}, mctx)
                trial = g.add("evaluate", {"robot": spec.get("robot", "arm"), "density": density},
                              {"transfer": moved, "target_mesh": target, "source_mesh": source, "region": region,
                               "convex_parts": convex}, mctx)
                labels.append([spec.get("target_object") or name, int(d), m, t])
                for kind, key in (("match", match), ("match_eval", score), ("transfer", moved), ("evaluate", trial)):
                    keys[kind].append(key)
    g.outputs |= {f"{name}/{k_}": v for k_, v in (("segment", seg), ("region", region), ("plan", grasps))}
    return labels, keys


def build_run(g: Graph, spec: dict) -> None:
    """One object: its source branch, every target x trial x method, one results table."""
    labels, keys = add_object_trials(g, spec)
    results = g.add("results", {"labels": labels}, {"trials": keys["evaluate"]}, {"role": "job"})
    g.outputs |= {"results": results, "segment": g.outputs[f"{spec['object']}/segment"],
                  "region": g.outputs[f"{spec['object']}/region"], "plan": g.outputs[f"{spec['object']}/plan"],
                  **{f"{kind}s": v for kind, v in keys.items()}}


def build_table1(g: Graph, spec: dict) -> None:
    """The paper's experiment: several objects (each with its region), every target x
    trial x method, one results table over all of them."""
    all_labels, all_keys = [], {"match": [], "match_eval": [], "transfer": [], "evaluate": []}
    for name, region in spec["objects"]:
        # an imported object's digests and density, from spec["user_objects"][name]
        imported = spec.get("user_objects", {}).get(name, {})
        target = {"target_object": f"{name}-{spec['variant']}"} if spec.get("variant") else {}
        labels, keys = add_object_trials(g, {**spec, "object": name, "region": region, "name_in_paths": True,
                                             **imported, **target})
        all_labels += labels
        for kind in all_keys:
            all_keys[kind] += keys[kind]
    results = g.add("results", {"labels": all_labels}, {"trials": all_keys["evaluate"]}, {"role": "job"})
    g.outputs |= {"results": results, **{f"{kind}s": v for kind, v in all_keys.items()}}


BUILDERS: dict[str, Callable[[Graph, dict], None]] = {
    "scan": build_scan,
    "segments": build_segments,
    "match": build_match,
    "run": build_run,
    "table1": build_table1,
}


def build(job_id: str, kind: str, spec: dict[str, Any]) -> Graph:
    if kind not in BUILDERS:
        raise InvalidInputError(f"unknown job kind {kind!r}; valid: {', '.join(BUILDERS)}")
    g = Graph(job_id, kind)
    BUILDERS[kind](g, spec)
    return g
