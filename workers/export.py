"""A finished job's correspondences as files (`fmgrasp results JOB --export DIR`), in
the same format as `fmgrasp correspond` (pipeline.match.files): one .npz per match
with p2p_12, p2p_21, C_12 (FM's; CPD and ICP have none) and the parameters, beside the
two meshes it maps between (.ply, in the job's vertex order, which the maps index), and a
manifest of which job wrote which file (MANIFEST)."""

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


#: Which job wrote each file of an export directory (file name -> job id), so that a second
#: export into the same directory never silently replaces a mesh an earlier map indexes.
MANIFEST = "fmgrasp-export.json"


def _manifest(out: Path) -> dict[str, str]:
    try:
        return dict(json.loads((out / MANIFEST).read_text())["files"])
    except FileNotFoundError:
        return {}
    except (ValueError, KeyError, TypeError):
        raise InvalidInputError(f"{out / MANIFEST} is not an fmgrasp export manifest; export to another directory") from None


def export_maps(store: ArtifactStore, record: dict, out: Path) -> list[Path]:
    """Write every match of the job `record` under `out`; returns the files written.
    The graph is rebuilt from the record's spec (its keys are a function of it).

    Refused (InvalidInputError, nothing written) where a file it would write is already
    there and was not written by this job's export (MANIFEST): file names carry the object,
    deformation and trial, not the perception or the job, and a map must never end up
    beside a mesh of another job that it does not index."""
    graph = jobspecs.build(record["job_id"], record["kind"], record["spec"])
    recorded = {n["key"] for n in record.get("nodes", [])}
    if recorded and recorded != set(graph.nodes):
        raise InvalidInputError(f"job {record['job_id']} ran on another version of fmgrasp (its stage keys differ "
                                f"from today's): run it again to export its maps")
    matches = [n for n in graph.nodes.values() if n.stage == "match"]
    if not matches:
        raise InvalidInputError(f"job {record['job_id']} ({record['kind']}) has no correspondence to export")
    job = record["job_id"]
    fallback = str(record["spec"].get("object", "object"))
    writes: dict[str, object] = {}  # file name -> what goes in it, in the order written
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
                writes.setdefault(f"{stem}.ply", shapes[role].arrays)
            params = {"method": node.params["method"], **node.params.get("options", {}),
                      "job_id": job, "source_mesh": f"{source}.ply", "target_mesh": f"{target}.ply"}
            arrays = {"p2p_12": corr.arrays["p2p_12"], "p2p_21": corr.arrays["p2p_21"],
                      "params": np.array(json.dumps(params, sort_keys=True))}
            if "C_12" in corr.arrays:
                arrays["C_12"] = corr.arrays["C_12"]
            writes[f"{target}_{node.params['method']}.npz"] = arrays
    owners = _manifest(out) if out.is_dir() else {}
    clash = [name for name in writes if (out / name).exists() and owners.get(name) != job]
    if clash:
        others = sorted({owners[name] for name in clash if name in owners})
        by = f"job {', '.join(others)}'s export" if others else "something other than this job's export"
        raise InvalidInputError(f"{out} already holds {', '.join(clash[:3])}{' ...' if len(clash) > 3 else ''} "
                                f"from {by}; export job {job} to another directory (or remove those files)")
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for name, content in writes.items():
        path = out / name
        if name.endswith(".ply"):
            write_mesh(path, content["vertices"], content["faces"])
        else:
            np.savez(path, **content)
        written.append(path)
        owners[name] = job
    (out / MANIFEST).write_text(json.dumps({"files": owners}, indent=1, sort_keys=True) + "\n")
    return written
