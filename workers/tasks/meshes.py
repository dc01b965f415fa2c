"""The tasks that give a job its meshes.

- `scan` + `mesh` (`--perception scan`, the default): the wrist camera scans the object
  placed by the trial seed, and the cloud is meshed — what a robot would have;
- `object_mesh` (`--perception groundtruth`): the true surface, remeshed.

Both end in a mesh artifact of one shape: `vertices`, `faces` (robot base frame for
scans, object frame for ground truth) and, for evaluation only, `gt_template_index` and
`gt_part` (each vertex's nearest template vertex on the true object, and its part).
"""

from __future__ import annotations

import time

import numpy as np

from pipeline import objects
from workers import entities
from workers.app import app
from workers.artifacts import Artifact
from workers.recording import log_mesh, stage_recording
from workers.stage import (cached, get_store, json_safe, recording_part, recordings_dir, result, role_path,
                           task_options)

#: Depth images are stored as uint16 in steps of this many metres (0.1 mm, up to 6.5 m):
#: a tenth of the depth noise floor, half the bytes of float32.
DEPTH_UNIT_M = 1e-4


def vertex_parts(mesh_art: Artifact) -> tuple[np.ndarray, tuple[str, ...]]:
    """Ground truth of a mesh artifact: each vertex's part (of its template vertex).

    For the user stand-in (region by part name) and for evaluation only (DESIGN §1.1).
    """
    return mesh_art.arrays["gt_part"], tuple(mesh_art.meta["part_names"])


def _log_mesh_artifact(ctx: dict, mesh_art: Artifact) -> None:
    parts, names = vertex_parts(mesh_art)
    with stage_recording(recordings_dir(), ctx["job_id"], "mesh", recording_part(ctx)) as rec:
        log_mesh(rec, entities.mesh(role_path(ctx)), mesh_art.arrays["vertices"], mesh_art.arrays["faces"],
                 objects.part_colors(names)[parts])


# --------------------------------------------------------------------------- ground truth


@app.task(**task_options("object_mesh"))
def object_mesh(ctx: dict, spec: dict) -> dict:
    """The ground-truth surface of a dataset deformation (`--perception groundtruth`).

    spec : {"object", "deformation", "vertices": n or None (None = the template mesh
            itself), "remesh_seed"}. Remeshing to n vertices gives each shape its own
            triangulation, as a scan would (source and target are never one mesh).
    """
    from pipeline import remesh as remesh_stage  # Open3D: loaded by the task, not by `fmgrasp --help`

    t0 = time.perf_counter()
    params = {"object": spec["object"], "deformation": int(spec["deformation"]),
              "vertices": None if spec.get("vertices") is None else int(spec["vertices"]),
              "remesh_seed": int(spec.get("remesh_seed", 0))}

    def compute():
        inst = objects.load_object(params["object"], params["deformation"])
        if params["vertices"] is None:
            mesh, template = inst.mesh, np.arange(inst.mesh.n_vertices, dtype=np.int64)
        else:
            mesh, template = remesh_stage.remesh(inst.mesh, params["vertices"], seed=params["remesh_seed"])
        arrays = {"vertices": mesh.vertices, "faces": mesh.faces,
                  "gt_template_index": template, "gt_part": inst.labels[template]}
        meta = {**params, "perception": "groundtruth", "n_vertices": mesh.n_vertices, "n_faces": len(mesh.faces),
                "part_names": list(inst.part_names)}
        return arrays, meta

    version = objects.DATASET_VERSION * 1000 + remesh_stage.VERSION
    artifact, hit = cached(get_store(), "object_mesh", version, params, {}, compute)
    _log_mesh_artifact(ctx, artifact)
    return result("object_mesh", artifact, hit, t0, dict(artifact.meta), [])


# --------------------------------------------------------------------------- collision shape


def convex_parts_artifact(store, spec: dict) -> tuple[Artifact, bool]:
    """The (cached) convex decomposition of a dataset deformation, in its object frame:
    the collision shape of its simulated body (seconds to compute, so computed once).

    spec : {"object", "deformation"}
    """
    from pipeline.sim import body

    params = {"object": spec["object"], "deformation": int(spec["deformation"])}

    def compute():
        t = time.perf_counter()
        parts = body.convex_decomposition(objects.load_object(params["object"], params["deformation"]).mesh)
        meta = {**params, "n_hulls": len(parts.hulls), "max_bulge": parts.max_bulge,
                "volume_ratio": parts.volume_ratio, "seconds": time.perf_counter() - t}
        return parts.to_arrays(), meta

    version = objects.DATASET_VERSION * 1000 + body.VERSION
    return cached(store, "convex_parts", version, params, {}, compute)


@app.task(**task_options("convex_parts"))
def convex_parts(ctx: dict, spec: dict) -> dict:
    """The collision shape of a dataset deformation (for the simulated grasp tests)."""
    t0 = time.perf_counter()
    artifact, hit = convex_parts_artifact(get_store(), spec)
    return result("convex_parts", artifact, hit, t0, dict(artifact.meta), [])


# --------------------------------------------------------------------------- scan


def _scan_arrays(s) -> dict[str, np.ndarray]:
    """A ScanResult as plain arrays; unreached views carry NaN poses and empty depth."""
    n = len(s.views)
    nan44 = np.full((4, 4), np.nan)
    depth = np.zeros((n, s.height, s.width), np.uint16)
    for i, v in enumerate(s.views):
        if v.depth is not None:
            depth[i] = np.clip(np.round(v.depth / DEPTH_UNIT_M), 0, 65535).astype(np.uint16)
    return {
        "points": s.cloud.points,
        "normals": s.cloud.normals,
        "intrinsics": s.intrinsics,
        "base_from_object": s.base_from_object,
        "view_reached": np.array([v.reached for v in s.views]),
        "view_target_base_from_camera": np.stack([v.target_base_from_camera for v in s.views]),
        "view_base_from_camera": np.stack([v.base_from_camera if v.base_from_camera is not None else nan44
                                           for v in s.views]),
        "view_joints": np.stack([v.joints if v.joints is not None else np.full(7, np.nan) for v in s.views]),
        "view_position_error": np.array([v.position_error for v in s.views]),
        "view_rotation_error": np.array([v.rotation_error for v in s.views]),
        "view_camera_position": np.stack([v.camera_position for v in s.views]),
        "view_points": np.array([v.n_points for v in s.views], np.int64),
        "depth": depth,
    }


def scan_artifact(store, spec: dict) -> tuple[Artifact, bool]:
    """The (cached) scan of spec {"object", "deformation", "views", "seed"}."""
    from pipeline import scan as scan_stage

    params = {"object": spec["object"], "deformation": int(spec["deformation"]),
              "views": int(spec.get("views", 15)), "seed": int(spec.get("seed", 0))}

    def compute():
        inst = objects.load_object(params["object"], params["deformation"])
        s = scan_stage.scan(inst, views=params["views"], seed=params["seed"])
        meta = {**params, "width": s.width, "height": s.height, "stats": json_safe(s.stats),
                "timings": json_safe(list(s.timings.items())),  # pairs: the store sorts dict keys
                "view_reasons": [v.reason for v in s.views],
                "viewpoints": [[v.viewpoint.azimuth_deg, v.viewpoint.elevation_deg, v.viewpoint.distance]
                               for v in s.views]}
        return _scan_arrays(s), meta

    return cached(store, "scan", scan_stage.VERSION, params, {}, compute)


@app.task(**task_options("scan"))
def scan(ctx: dict, spec: dict) -> dict:
    """The wrist-camera scan of a dataset deformation placed by the trial seed.

    spec : {"object", "deformation", "views": 15, "seed": trial seed}
    """
    t0 = time.perf_counter()
    artifact, hit = scan_artifact(get_store(), spec)
    _log_scan(ctx, artifact)
    a, m = artifact.arrays, artifact.meta
    summary = {k: m[k] for k in ("object", "deformation", "views", "seed")}
    summary |= {"n_points": int(len(a["points"])), "stats": m["stats"], "timings": m["timings"],
                "unreachable": [{"view": i, "reason": r} for i, r in enumerate(m["view_reasons"]) if r]}
    return result("scan", artifact, hit, t0, summary, [])


def _log_scan(ctx: dict, scan_art: Artifact) -> None:
    """Each view: the camera (pinhole + pose by FK), its depth image, the arm's pose; the
    stitched cloud."""
    import rerun as rr

    from pipeline.sim import Scene, robot as sim_robot

    a, m = scan_art.arrays, scan_art.meta
    role = role_path(ctx)
    K = a["intrinsics"]
    with stage_recording(recordings_dir(), ctx["job_id"], "scan", recording_part(ctx)) as rec, Scene() as scene:
        for i, reached in enumerate(a["view_reached"]):
            view = entities.scan_view(role, i)
            if not reached:
                rec.log(f"{view}/unreachable", rr.TextLog(m["view_reasons"][i] or "unreachable"), static=True)
                continue
            T = a["view_base_from_camera"][i]
            rec.log(view, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True)
            rec.log(view, rr.Pinhole(image_from_camera=K, width=m["width"], height=m["height"],
                                     camera_xyz=rr.ViewCoordinates.RDF), static=True)
            rec.log(entities.scan_depth(role, i), rr.DepthImage(a["depth"][i], meter=1.0 / DEPTH_UNIT_M), static=True)
            chain = sim_robot.arm_chain_points(scene.client, scene.robot, a["view_joints"][i])
            rec.log(entities.robot(role, i), rr.LineStrips3D([chain]), static=True)
        rec.log(entities.scan_cloud(role), rr.Points3D(a["points"], radii=0.001), static=True)


# --------------------------------------------------------------------------- mesh


def mesh_artifact(store, scan_key: str, params: dict) -> tuple[Artifact, bool]:
    """The (cached) Poisson mesh of the scan artifact `scan_key`, params {"vertices": n},
    with its ground truth. The scan (depth images included) is read only on a miss."""
    from pipeline import mesh as mesh_stage
    from pipeline.sim.transforms import transform_points
    from pipeline.types import Mesh, PointCloud

    stage_params = {"vertices": int(params.get("vertices") or 3000)}

    def compute():
        scan_art = store.get(scan_key)
        cloud = PointCloud(scan_art.arrays["points"], scan_art.arrays["normals"])
        r = mesh_stage.reconstruct(cloud, n_vertices=stage_params["vertices"])
        # Ground truth, for evaluation only: the true object as it was placed.
        inst = objects.load_object(scan_art.meta["object"], scan_art.meta["deformation"])
        true_mesh = Mesh(transform_points(scan_art.arrays["base_from_object"], inst.mesh.vertices), inst.mesh.faces)
        template = mesh_stage.nearest_template_vertex(r.mesh, true_mesh.vertices)
        error = mesh_stage.reconstruction_error(r.mesh, true_mesh)
        arrays = {"vertices": r.mesh.vertices, "faces": r.mesh.faces,
                  "gt_template_index": template, "gt_part": inst.labels[template]}
        meta = {"object": scan_art.meta["object"], "deformation": scan_art.meta["deformation"],
                "seed": scan_art.meta["seed"], "perception": "scan", "n_vertices": r.mesh.n_vertices,
                "n_faces": len(r.mesh.faces), "watertight": bool(r.watertight), "stats": json_safe(r.stats),
                "timings": json_safe(list(r.timings.items())), "reconstruction_error": json_safe(error),
                "part_names": list(inst.part_names)}
        return arrays, meta

    return cached(store, "mesh", mesh_stage.VERSION, stage_params, {"scan": scan_key}, compute)


@app.task(**task_options("mesh"))
def mesh(scan_result: dict, ctx: dict, params: dict) -> dict:
    """Poisson reconstruction of a scan, decimated to `vertices` (the paper's 3000).

    params : {"vertices": n}
    """
    t0 = time.perf_counter()
    store = get_store()
    artifact, hit = mesh_artifact(store, scan_result["key"], params)
    _log_mesh_artifact(ctx, artifact)
    return result("mesh", artifact, hit, t0, {k: v for k, v in artifact.meta.items() if k != "part_names"},
                  [scan_result])
