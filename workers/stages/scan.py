"""scan: the wrist camera scans a dataset shape placed by the trial seed (pipeline.scan)."""

from __future__ import annotations

import numpy as np

from pipeline import scan as scan_stage
from pipeline.scan import ScanParams
from workers import entities
from pipeline.types import json_safe
from workers.contract import Stage

#: Depth images are stored as uint16 in steps of this many metres (0.1 mm, up to 6.5 m):
#: a tenth of the depth noise floor, half the bytes of float32.
DEPTH_UNIT_M = 1e-4
#: A cache hit logs the depth images at 1/HIT_DEPTH_STRIDE resolution: the job that
#: computed the scan has them in full, and 15 full images are most of a recording's bytes.
HIT_DEPTH_STRIDE = 4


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


def compute(inputs, p: ScanParams):
    inst = inputs.true_object(p.object, p.deformation, p.digest)
    s = scan_stage.scan(inst, views=p.views, seed=p.seed)
    meta = {**p.to_dict(), "width": s.width, "height": s.height, "stats": json_safe(s.stats),
            "timings": json_safe(list(s.timings.items())),  # pairs: the store sorts dict keys
            "view_reasons": [v.reason for v in s.views],
            "viewpoints": [[v.viewpoint.azimuth_deg, v.viewpoint.elevation_deg, v.viewpoint.distance]
                           for v in s.views]}
    return _scan_arrays(s), meta


def summarize(artifact, inputs, p: ScanParams) -> dict:
    a, m = artifact.arrays, artifact.meta
    return {**{k: m[k] for k in ("object", "deformation", "views", "seed")},
            "n_points": int(len(a["points"])), "stats": m["stats"], "timings": m["timings"],
            "unreachable": [{"view": i, "reason": r} for i, r in enumerate(m["view_reasons"]) if r]}


def log(rec, artifact, inputs, ctx, hit: bool) -> None:
    """Each view: the camera (pinhole + pose by FK), its depth image, the arm's pose as a
    stick figure beside it (not under the pinhole: it is not in the camera's frame); the
    stitched cloud."""
    import rerun as rr

    from pipeline.sim import Scene, robot as sim_robot

    from workers.recording import place

    a, m = artifact.arrays, artifact.meta
    place(rec, entities.scan_root(ctx), ctx, "scan")
    stride = HIT_DEPTH_STRIDE if hit else 1
    K = np.array(a["intrinsics"], dtype=np.float64)
    K_logged = K.copy()
    K_logged[:2] /= stride
    with Scene() as scene:
        for i, reached in enumerate(a["view_reached"]):
            view = entities.scan_view(ctx, i)
            if not reached:
                rec.log(f"{view}/unreachable", rr.TextLog(m["view_reasons"][i] or "unreachable"), static=True)
                continue
            T = a["view_base_from_camera"][i]
            depth = a["depth"][i][::stride, ::stride]
            rec.log(view, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True)
            rec.log(entities.scan_camera(ctx, i), rr.Pinhole(
                image_from_camera=K_logged, width=depth.shape[1], height=depth.shape[0],
                camera_xyz=rr.ViewCoordinates.RDF), static=True)
            rec.log(entities.scan_depth(ctx, i), rr.DepthImage(depth, meter=1.0 / DEPTH_UNIT_M), static=True)
            chain = sim_robot.arm_chain_points(scene.client, scene.robot, a["view_joints"][i])
            rec.log(entities.robot(ctx, i), rr.LineStrips3D([chain]), static=True)
    rec.log(entities.scan_cloud(ctx), rr.Points3D(a["points"], radii=0.001), static=True)


STAGE = Stage(name="scan", version=1, params=ScanParams, inputs={}, produces="scan",
              compute=compute, summarize=summarize, log=log, limits=(600, 660))
