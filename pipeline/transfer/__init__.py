"""The transfer stage (paper §III-D, Algorithm 1): ranked source grasps -> one feasible grasp on the target.

    T_21 = kabsch(V_1[region], V_2[p2p_12[region]])                 eq. 2, once per call
    for each ranked grasp g_i (best first, at most max_grasps):
        g_Y = T_21 g_i                                               the transferred pose
        reach check at g_Y: IK of pre-grasp and grasp, joint limits,  Algorithm 1, line 7
            the approach, the arm against table and target
        g'_Y = eq. 3 from g_Y (replan.py)                             local re-planning
        geometric checks at g'_Y: gripper against target and table,
            both fingers close on the target
        reach check at g'_Y, backing off towards g_Y where it fails
        first grasp passing everything is chosen; every one tried is recorded
                                                                      with why it failed

Modules: `rigid` (Kabsch, eq. 2), `fingers` (the finger-closing model, p_c), `contacts`
(surface samples, p_X on the source and p_Y on the target), `collide` (gripper boxes
against points and the table), `reach` (IK and arm collisions), `replan` (eq. 3),
`params`, `result`. Pure computation: a PyBullet scene for IK is made (and closed) inside
unless the caller passes one.
"""

from __future__ import annotations

import contextlib
import logging
import time

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.geometry import kabsch
from pipeline.grasp import GRIPPER, GraspSet, GripperModel
from pipeline.sim import Scene
from pipeline.sim.transforms import transform_points
from pipeline.transfer.contacts import SourceContacts, corresponded_contacts, surface_points
from pipeline.transfer.fingers import finger_contacts
from pipeline.transfer.params import TransferParams
from pipeline.transfer.reach import Reach
from pipeline.transfer.replan import GraspGeometry, replan_grasp
from pipeline.transfer.result import REASONS, GraspRecord, TransferResult, rejection_counts
from pipeline.transfer.rigid import local_transform, region_transform
from pipeline.types import Mesh

log = logging.getLogger(__name__)

VERSION = 1

__all__ = [
    "REASONS",
    "VERSION",
    "GraspRecord",
    "TransferParams",
    "TransferResult",
    "finger_contacts",
    "kabsch",
    "surface_points",
    "transfer_grasps",
]

# Fractions of the re-planned change tried, in turn, when the re-planned pose fails the
# reach check: the search moved from a verified pose, so stepping back towards it finds a
# reachable one (fraction 0 is g_Y itself, reachable by then).
_BACK_OFF = (1.0, 0.5, 0.25, 0.0)


def transfer_grasps(grasps_1: GraspSet, vertices_1, region_1, vertices_2, faces_2, p2p_12,
                    base_from_mesh_2, *, params: TransferParams = TransferParams(), scene=None,
                    faces_1=None, gripper: GripperModel = GRIPPER) -> TransferResult:
    """Transfer ranked grasps from the source mesh to the target and take the first feasible one.

    grasps_1         : GraspSet, ranked, in the mesh_1 frame
    vertices_1       : (n1, 3) float64 source mesh vertices
    region_1         : (n1,) bool, the chosen region (>= 3 vertices, not on one line)
    vertices_2       : (n2, 3) float64, faces_2 : (m2, 3) int64, the target mesh in its frame
    p2p_12           : (n1,) int64, p2p_12[i] = the target vertex matched to source vertex i
    base_from_mesh_2 : (4, 4) where the target lies in the robot base frame (identity for
                       scanned meshes, already in the base frame)
    scene            : an entered `pipeline.sim.Scene` to run IK in (None: one is made and
                       closed here); its arm state is left as it was
    faces_1          : (m1, 3) int64 source faces, optional: with them the source contacts
                       of params.source_contacts = "model" are found on face samples too,
                       not on the vertices alone
    Returns a TransferResult; no feasible grasp is a result (chosen None, with its reason),
    bad input an InvalidInputError.
    """
    started = time.perf_counter()
    vertices_1, region_1, mesh_2, p2p_12, base_from_mesh_2 = _checked(
        grasps_1, vertices_1, region_1, vertices_2, faces_2, p2p_12, base_from_mesh_2, params)
    if faces_1 is not None:
        faces_1 = Mesh(vertices_1, faces_1).faces
    if scene is not None and getattr(scene, "client", None) is None:
        raise InvalidInputError("scene must be an entered pipeline.sim.Scene (with Scene(...) as scene:)")
    mesh_2_from_mesh_1, rms = region_transform(vertices_1, region_1, mesh_2.vertices, p2p_12)
    common = {"n_grasps": len(grasps_1), "mesh_2_from_mesh_1": mesh_2_from_mesh_1, "region_rms": rms,
              "base_from_mesh_2": base_from_mesh_2, "params": params.to_dict(), "version": VERSION}
    if len(grasps_1) == 0:
        return TransferResult(chosen=None, reason="no grasps to transfer", records=(), **common)
    points_2 = surface_points(mesh_2.vertices, mesh_2.faces, params.sample_spacing, order="F")
    source = SourceContacts(vertices_1, faces_1, params, gripper) if params.source_contacts == "model" else None
    records = []
    with contextlib.ExitStack() as stack:
        if scene is None:
            scene = stack.enter_context(Scene(None, gravity=False))
        reach = stack.enter_context(
            Reach(scene, transform_points(base_from_mesh_2, mesh_2.vertices), params, gripper))
        for rank in range(min(len(grasps_1), params.max_grasps)):
            record, chosen = _try_grasp(rank, grasps_1, source, vertices_1, region_1, mesh_2_from_mesh_1, mesh_2.vertices,
                                        p2p_12, points_2, base_from_mesh_2, reach, params, gripper)
            records.append(record)
            log.debug("grasp %d: %s %s", rank, record.reason or "feasible", record.detail)
            if chosen is not None:
                log.info("transfer: grasp %d of %d taken after %d rejected (%.2f s)", rank, len(grasps_1), rank,
                         time.perf_counter() - started)
                mesh_2_from_tcp, check, evaluation = chosen
                return TransferResult(
                    chosen=rank, reason=None, records=records, mesh_2_from_tcp=mesh_2_from_tcp,
                    base_from_tcp=base_from_mesh_2 @ mesh_2_from_tcp, joints_pregrasp=check.joints_pregrasp,
                    joints_grasp=check.joints_grasp, contacts=evaluation.contacts, opening=record.opening,
                    **common)
    counts = ", ".join(f"{n} {reason}" for reason, n in rejection_counts(records).items())
    reason = f"no feasible grasp among the {len(records)} tried of {len(grasps_1)}: {counts}"
    log.info("transfer: %s (%.2f s)", reason, time.perf_counter() - started)
    return TransferResult(chosen=None, reason=reason, records=records, **common)


def _opening(width: float, params: TransferParams, gripper: GripperModel) -> float:
    if params.opening_clearance is None:
        return gripper.stroke
    return float(min(gripper.stroke, width + 2.0 * params.opening_clearance))


def _try_grasp(rank, grasps_1, source, vertices_1, region_1, mesh_2_from_mesh_1, vertices_2, p2p_12, points_2,
               base_from_mesh_2, reach: Reach, params: TransferParams, gripper: GripperModel):
    """(GraspRecord, chosen): chosen = (mesh_2_from_tcp, ReachCheck, PoseEval) or None."""
    mesh_1_from_tcp = grasps_1.mesh_from_tcp[rank]
    if params.kabsch_sigma > 0:
        mesh_2_from_mesh_1, _ = local_transform(vertices_1, region_1, vertices_2, p2p_12,
                                                grasps_1.contacts[rank].mean(axis=0), params.kabsch_sigma)
    mesh_2_from_tcp = mesh_2_from_mesh_1 @ mesh_1_from_tcp
    opening = _opening(grasps_1.width[rank], params, gripper)
    p_Y, c, p_X = corresponded_contacts(grasps_1, rank, source, vertices_1, vertices_2, p2p_12,
                                        mesh_2_from_mesh_1, opening)
    geometry = GraspGeometry(points_2, mesh_2_from_tcp, p_Y, base_from_mesh_2, opening, params, gripper)
    before = geometry.evaluate(np.zeros(6))
    base = {"rank": rank, "opening": opening, "contact_vertices_1": c, "p_X": p_X,
            "mesh_2_from_tcp_kabsch": mesh_2_from_tcp, "p_Y": p_Y,
            "p_c_before": before.contacts, "residual_before": before.residual, "cost_before": before.cost}
    at_kabsch = reach.check(base_from_mesh_2 @ mesh_2_from_tcp)
    base["ik_errors_kabsch"] = at_kabsch.ik_errors
    if at_kabsch.reason is not None:
        return GraspRecord(reason=at_kabsch.reason, detail=at_kabsch.detail, **base), None
    delta, after = replan_grasp(geometry, params)
    replanned = {"mesh_2_from_tcp_replanned": geometry.pose(delta), "delta": delta, "p_c_after": after.contacts,
                 "residual_after": after.residual, "cost_after": after.cost,
                 "n_evaluations": geometry.n_evaluations}
    if after.failures:
        return GraspRecord(reason=after.failures[0], detail="; ".join(after.details),
                           ik_errors=at_kabsch.ik_errors, **base, **replanned), None
    first_miss = None
    for fraction in _BACK_OFF:
        trial = fraction * delta
        evaluation = after if fraction == 1.0 else before if fraction == 0.0 else geometry.evaluate(trial)
        if evaluation.failures:
            continue
        pose = geometry.pose(trial)
        check = at_kabsch if not trial.any() else reach.check(base_from_mesh_2 @ pose)
        if check.reason is None:
            if fraction != 1.0:  # the record shows the pose actually taken
                replanned.update({"mesh_2_from_tcp_replanned": pose, "delta": trial,
                                  "p_c_after": evaluation.contacts, "residual_after": evaluation.residual,
                                  "cost_after": evaluation.cost, "n_evaluations": geometry.n_evaluations})
            record = GraspRecord(reason=None, detail="", ik_errors=check.ik_errors, **base, **replanned)
            return record, (pose, check, evaluation)
        first_miss = first_miss or check
        if not trial.any():
            break
    return GraspRecord(reason=first_miss.reason, detail=f"after re-planning: {first_miss.detail}",
                       ik_errors=first_miss.ik_errors, **base, **replanned), None


def _checked(grasps_1, vertices_1, region_1, vertices_2, faces_2, p2p_12, base_from_mesh_2, params):
    """The inputs as validated arrays, or an InvalidInputError that says what is wrong."""
    if not isinstance(grasps_1, GraspSet):
        raise InvalidInputError(f"grasps_1 must be a GraspSet, got {type(grasps_1).__name__}")
    if not isinstance(params, TransferParams):
        raise InvalidInputError(f"params must be a TransferParams, got {type(params).__name__}")
    vertices_1 = np.asarray(vertices_1, dtype=np.float64)
    if vertices_1.ndim != 2 or vertices_1.shape[1] != 3 or not np.isfinite(vertices_1).all():
        raise InvalidInputError(f"vertices_1 must be finite (n1, 3), got shape {vertices_1.shape}")
    n1 = len(vertices_1)
    mesh_2 = Mesh(vertices_2, faces_2)
    region_1 = np.asarray(region_1)
    if region_1.dtype != bool or region_1.shape != (n1,):
        raise InvalidInputError(f"region_1 must be a ({n1},) bool mask, got {region_1.dtype} {region_1.shape}")
    if region_1.sum() < 3:
        raise InvalidInputError(f"the region has {int(region_1.sum())} vertices; Kabsch needs at least 3")
    p2p_12 = np.asarray(p2p_12)
    if p2p_12.shape != (n1,) or not np.issubdtype(p2p_12.dtype, np.integer):
        raise InvalidInputError(f"p2p_12 must be ({n1},) integers, got {p2p_12.dtype} {p2p_12.shape}")
    if n1 and (p2p_12.min() < 0 or p2p_12.max() >= mesh_2.n_vertices):
        raise InvalidInputError(f"p2p_12 must index the {mesh_2.n_vertices} target vertices, "
                                f"got [{p2p_12.min()}, {p2p_12.max()}]")
    cv = grasps_1.contact_vertices
    if cv.size and (cv.min() < 0 or cv.max() >= n1):
        raise InvalidInputError(f"grasps_1.contact_vertices must index the {n1} source vertices")
    T = np.asarray(base_from_mesh_2, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all() or not np.allclose(T[3], [0, 0, 0, 1]) \
            or not np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-6) or np.linalg.det(T[:3, :3]) < 0:
        raise InvalidInputError("base_from_mesh_2 must be a rigid (4, 4) transform")
    return vertices_1, region_1, mesh_2, p2p_12.astype(np.int64), T
