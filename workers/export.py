"""A finished job's correspondences as files (`fmgrasp results JOB --export DIR`), in
the same format as `fmgrasp correspond` (pipeline.match.files): one .npz per match
with p2p_12, p2p_21, C_12 and the parameters, beside the two meshes it maps between
(.ply, in the job's vertex order, which the maps index)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.meshio import write_mesh
from workers import jobspecs
from workers.artifacts import ArtifactStore, MissingArtifactError


def _name(ctx: dict, fallback: str) -> str:
    parts = [ctx.get("object") or fallback, f"d{ctx.get('deformation', 0)}"]
    if ctx.get("role") == "target":
        parts.append(f"t{ctx.get('trial', 0)}")
    return "_".join(parts)


def export_maps(store: ArtifactStore, record: dict, out: Path) -> list[Path]:
    """Write every match of the job `record` under `out`; returns the files written.
    The graph is rebuilt from the record's spec (its keys are a function of it)."""
    graph = jobspecs.build(record["job_id"], record["kind"], record["spec"])
    recorded = {n["key"] for n in record.get("nodes", [])}
    if recorded and recorded != set(graph.nodes):
        raise InvalidInputError(f"job {record['job_id']} ran on another version of fmgrasp (its stage keys differ "
                                f"from today's): run it again to export its maps")
    matches = [n for n in graph.nodes.values() if n.stage == "match"]
    if not matches:
        raise InvalidInputError(f"job {record['job_id']} ({record['kind']}) has no correspondence to export")
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    fallback = str(record["spec"].get("object", "object"))
    meshes_done: set[str] = set()
    for node in matches:
        try:
            corr = store.get(node.key)
            shapes = {role: store.get(node.inputs[role]) for role in ("source_mesh", "target_mesh")}
        except MissingArtifactError as e:
            raise InvalidInputError(f"{e} (the cache was cleared since the job ran: run it again)") from None
        for ctx in node.contexts:
            source = _name({**ctx, "role": "source", "deformation": 0}, fallback)
            target = _name(ctx, fallback)
            for role, stem in (("source_mesh", source), ("target_mesh", target)):
                if stem in meshes_done:
                    continue
                a = shapes[role].arrays
                write_mesh(out / f"{stem}.ply", a["vertices"], a["faces"])
                written.append(out / f"{stem}.ply")
                meshes_done.add(stem)
            path = out / f"{target}_{node.params['method']}.npz"
            params = {"method": node.params["method"], **node.params.get("options", {}),
                      "job_id": record["job_id"], "source_mesh": f"{source}.ply", "target_mesh": f"{target}.ply"}
            arrays = {"p2p_12": corr.arrays["p2p_12"], "p2p_21": corr.arrays["p2p_21"],
                      "params": np.array(json.dumps(params, sort_keys=True))}
            if "C_12" in corr.arrays:
                arrays["C_12"] = corr.arrays["C_12"]
            np.savez(path, **arrays)
            written.append(path)
    return written
