"""A finished job's correspondences as files (`fmgrasp results JOB --export DIR`), in
the same format as `fmgrasp correspond` (pipeline.match.files): one .npz per match
with p2p_12, p2p_21, C_12 (FM's; CPD and ICP have none) and the parameters, beside the
two meshes it maps between (.ply, in the job's vertex order, which the maps index), and a
manifest of what each file holds (MANIFEST)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.atomicfile import save_npz, write_replacing
from pipeline.errors import InvalidInputError
from pipeline.meshio import write_mesh
from workers import jobspecs
from workers.artifacts import ArtifactStore, MissingArtifactError


def _name(ctx: dict, fallback: str) -> str:
    parts = [ctx.get("object") or fallback, f"d{ctx.get('deformation', 0)}"]
    if ctx.get("role") == "target":
        parts.append(f"t{ctx.get('trial', 0)}")
    return "_".join(parts)


#: What each file of an export directory holds: file name -> {"key": the artifact key of
#: its content (the mesh's, or the match's for a map), "job_id": the job that exported
#: it}. A second export into the directory may rewrite a file of the same content (the
#: same job again, or another job sharing the cached artifact) but never replaces a
#: mesh an earlier map indexes with another one.
MANIFEST = "fmgrasp-export.json"
MANIFEST_VERSION = 1


def _manifest(out: Path) -> dict[str, dict]:
    try:
        doc = json.loads((out / MANIFEST).read_text())
        if doc.get("version") != MANIFEST_VERSION:
            raise ValueError(doc.get("version"))
        return {name: dict(entry) for name, entry in doc["files"].items()}
    except FileNotFoundError:
        return {}
    except (ValueError, KeyError, TypeError, AttributeError):
        raise InvalidInputError(f"{out / MANIFEST} is not an fmgrasp export manifest (version {MANIFEST_VERSION}); "
                                "export to another directory") from None


def export_maps(store: ArtifactStore, record: dict, out: Path) -> list[Path]:
    """Write every match of the job `record` under `out`; returns the files written.
    The graph is rebuilt from the record's spec (its keys are a function of it).

    Refused (InvalidInputError, nothing written) where a file it would write is already
    there with other content, or was not written by an export (MANIFEST): file names carry
    the object, deformation and trial, not the perception or the job, and a map must never
    end up beside a mesh it does not index. The manifest is written first, claiming the
    names, so an export interrupted half-way is completed by running it again."""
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
    writes: dict[str, tuple[str, dict]] = {}  # file name -> (content's artifact key, arrays), in write order
    for node in matches:
        try:
            corr = store.get(node.key)
            shapes = {role: store.get(node.inputs[role]) for role in ("source_mesh", "target_mesh")}
        except MissingArtifactError as e:
            raise InvalidInputError(f"{e} (the cache was cleared since the job ran: run it again)") from None
        # the object each mesh is of, from the mesh itself: a context names no object, and
        # a variant target (`--target pipe-b`) is not the job's object
        objects = {role: shapes[role].meta.get("object") for role in shapes}
        for ctx in node.contexts:
            source = _name({**ctx, "role": "source", "deformation": 0, "object": objects["source_mesh"]}, fallback)
            target = _name({**ctx, "object": objects["target_mesh"] or ctx.get("object")}, fallback)
            for role, stem in (("source_mesh", source), ("target_mesh", target)):
                writes.setdefault(f"{stem}.ply", (node.inputs[role], shapes[role].arrays))
            params = {"method": node.params["method"], **node.params.get("options", {}),
                      "job_id": job, "source_mesh": f"{source}.ply", "target_mesh": f"{target}.ply"}
            arrays = {"p2p_12": corr.arrays["p2p_12"], "p2p_21": corr.arrays["p2p_21"],
                      "params": np.array(json.dumps(params, sort_keys=True))}
            if "C_12" in corr.arrays:
                arrays["C_12"] = corr.arrays["C_12"]
            writes[f"{target}_{node.params['method']}.npz"] = (node.key, arrays)
    entries = _manifest(out) if out.is_dir() else {}
    clash = [name for name, (key, _) in writes.items()
             if (out / name).exists() and entries.get(name, {}).get("key") != key]
    if clash:
        others = sorted({entries[name]["job_id"] for name in clash if name in entries})
        by = ((f"job {others[0]}'s export" if len(others) == 1 else f"the exports of jobs {', '.join(others)}")
              if others
              else f"something that is not in its {MANIFEST} (another program, or an older fmgrasp's export)")
        raise InvalidInputError(f"{out} already holds {', '.join(clash[:3])}{' ...' if len(clash) > 3 else ''} "
                                f"from {by}, with other content; export job {job} to another directory "
                                f"(or remove those files)")
    out.mkdir(parents=True, exist_ok=True)
    entries |= {name: {"key": key, "job_id": job} for name, (key, _) in writes.items()}
    doc = {"version": MANIFEST_VERSION, "files": entries}
    write_replacing(out / MANIFEST, lambda tmp: tmp.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n"))
    written: list[Path] = []
    for name, (_, content) in writes.items():
        path = out / name
        if name.endswith(".ply"):
            write_replacing(path, lambda tmp: write_mesh(tmp, content["vertices"], content["faces"]))
        else:
            write_replacing(path, lambda tmp: save_npz(tmp, content))
        written.append(path)
    return written
