"""plan_grasps: ranked parallel-jaw grasps whose two contacts lie in a region of a mesh.

Steps (the tcp frame: docs/architecture.md, "Frames"):

1. a voxel cloud with outward normals from the mesh surface; each point's zero-moment
   shift and its LoCoMo metric against a flat finger;
2. the region's pairs inside the friction cone and the stroke;
3. for each pair, `orientations` approaches about the contact axis, kept when they come
   from above within max_tilt_deg, and `depths` tcp positions along the approach, from
   the deepest the table allows to the contacts at the fingertips;
4. a score per pose: the two contacts' LoCoMo metrics against the pads (which lose
   support near the fingertip), the pair's alignment with the closing axis, its
   closeness to the region's centre and to the object's centre of mass (the lever of
   gravity on the grip), and how upright the approach is;
5. best first: the open gripper swept along its approach against the cloud, the closing
   pads against the points in their way, and near-copies of better grasps dropped, until
   max_grasps are kept.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from pipeline.errors import InvalidInputError
from pipeline.grasp import GRIPPER, GraspSet, GripperModel, postgrasp_pose, pregrasp_pose
from pipeline.plan.cloud import MIN_COHERENCE, Cloud, centre_of_mass, sample_cloud
from pipeline.plan.collision import CollisionCloud, closing_boxes, folded_boxes
from pipeline.plan.locomo import antipodal_pairs, finger_shift, locomo_metric, zero_moment_shift
from pipeline.plan.params import PlanParams, check_against_gripper
from pipeline.plan.poses import approaches_from_above, frames, make_poses, tcp_depth

#: Bump when this module's results change (it enters the plan stage's cache key).
VERSION = 2

log = logging.getLogger(__name__)

#: Candidates tested for collision per round, best first.
ROUND = 256
#: The collision tests run first on one cloud point per cell this many voxels wide (the
#: coarsest first): a hit there is a hit of the full cloud, and most candidates are
#: rejected by a few hundred points.
COARSE_CELLS = (6.0, 3.0)


@dataclass(frozen=True, eq=False)
class Candidates:
    """Grasp poses before the collision tests, one row per pose, best first.

    x, z, origin : (P, 3) float64, the tcp's closing axis, approach and position in the
    mesh frame; a, b : (P,) int64 cloud indices of finger a's and finger b's contacts;
    width, score : (P,) float64
    """

    x: np.ndarray
    z: np.ndarray
    origin: np.ndarray
    a: np.ndarray
    b: np.ndarray
    width: np.ndarray
    score: np.ndarray

    def __len__(self) -> int:
        return len(self.score)

    def mesh_from_tcp(self, index) -> np.ndarray:
        """(n, 4, 4) float64 poses of the candidates at `index`."""
        return make_poses(self.x[index], self.z[index], self.origin[index])


def _check_inputs(vertices, faces, region, table_z, gripper, params):
    if not isinstance(params, PlanParams):
        raise InvalidInputError(f"params must be a PlanParams, got {type(params).__name__}")
    if not isinstance(gripper, GripperModel):
        raise InvalidInputError(f"gripper must be a GripperModel, got {type(gripper).__name__}")
    check_against_gripper(params, gripper)
    try:
        V = np.asarray(vertices, dtype=np.float64)
        F = np.asarray(faces)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"vertices and faces must be numeric arrays: {exc}") from None
    if V.ndim != 2 or V.shape[1] != 3 or len(V) < 4:
        raise InvalidInputError(f"vertices must have shape (n, 3) with n >= 4, got {V.shape}")
    if not np.isfinite(V).all():
        raise InvalidInputError("vertices contain NaN or infinite coordinates")
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise InvalidInputError(f"faces must have shape (m, 3) with m >= 1, got {F.shape}")
    if not np.issubdtype(F.dtype, np.integer):
        raise InvalidInputError(f"faces must be integer vertex indices, got dtype {F.dtype}")
    F = F.astype(np.int64)
    if F.min() < 0 or F.max() >= len(V):
        raise InvalidInputError(f"face indices must lie in [0, {len(V) - 1}], got [{F.min()}, {F.max()}]")
    if region is not None:
        region = np.asarray(region)
        if region.dtype != np.bool_:
            raise InvalidInputError(f"region must be a bool vertex mask, got dtype {region.dtype}")
        if region.shape != (len(V),):
            raise InvalidInputError(f"region must have shape ({len(V)},), one flag per vertex, got {region.shape}")
    if isinstance(table_z, bool) or not isinstance(table_z, (int, float, np.integer, np.floating)) \
            or not math.isfinite(table_z):
        raise InvalidInputError(f"table_z must be a finite number, got {table_z!r}")
    return V, F, region, float(table_z)


def pad_metric(shift: np.ndarray, z: np.ndarray, finger_z: np.ndarray, sigma: float) -> np.ndarray:
    """(P,) float64: LoCoMo of contacts with zero-moment shifts `shift` (P, 3) against a
    pad whose own shift is finger_z (P,) along the tcp's z axis `z` (P, 3)."""
    diff2 = np.einsum("ij,ij->i", shift, shift) - 2.0 * finger_z * np.einsum("ij,ij->i", shift, z) + finger_z**2
    return np.exp(-0.5 * diff2 / sigma**2)


def alignment(normal_a: np.ndarray, normal_b: np.ndarray, x: np.ndarray, params: PlanParams) -> np.ndarray:
    """(q,) float64 in (0, 1]: how square the surfaces face the pads, a Gaussian of the
    angles between each contact's normal and the closing axis (finger a's outward normal
    along +x, finger b's along -x). Flat parallel pads on a tilted face touch it at an
    edge, and a wedge squeezed between them twists out under load, long before the
    friction cone's limit.

    normal_a, normal_b, x : (q, 3) float64 unit vectors
    """
    angle_a = np.arccos(np.clip(np.einsum("ij,ij->i", normal_a, x), -1.0, 1.0))
    angle_b = np.arccos(np.clip(-np.einsum("ij,ij->i", normal_b, x), -1.0, 1.0))
    return np.exp(-0.5 * (angle_a**2 + angle_b**2) / math.radians(params.alignment_sigma_deg) ** 2)


def pair_priors(mid: np.ndarray, region_points: np.ndarray, com: np.ndarray, params: PlanParams) -> np.ndarray:
    """(q,) float64 in (0, 1]: where on the region a pair's midpoint mid (q, 3) sits.

    A factor for closeness to the region's centroid (not at its tips) and one for
    closeness to the object's centre of mass relative to the region's nearest point to it
    (gravity's lever on the grip through the rotate and shake tests), both Gaussians in
    units of the region's RMS radius.
    """
    centre = region_points.mean(0)
    spread = max(math.sqrt(float(np.mean(np.sum((region_points - centre) ** 2, axis=1)))), 1e-6)
    to_centre = np.linalg.norm(mid - centre, axis=1) / (params.centre_sigma * spread)
    nearest = np.linalg.norm(region_points - com, axis=1).min()
    lever = (np.linalg.norm(mid - com, axis=1) - nearest) / (params.lever_sigma * spread)
    return np.exp(-0.5 * (to_centre**2 + np.maximum(lever, 0.0) ** 2))


def candidate_poses(cloud: Cloud, shift: np.ndarray, in_region: np.ndarray, com: np.ndarray, table_z: float,
                    gripper: GripperModel, params: PlanParams) -> Candidates:
    """Every pose of the region's antipodal pairs that approaches from above and clears
    the table, scored, best first (exact ties broken by geometry alone).

    cloud : k points; shift : (k, 3) zero-moment shifts; in_region : (k,) bool;
    com : (3,) the object's centre of mass
    """
    P, N = cloud.points, cloud.normals
    sigma = params.sigma * gripper.contact_radius
    metric = locomo_metric(shift, sigma)

    cand = np.flatnonzero(in_region & (metric >= params.min_locomo) & (cloud.coherence >= MIN_COHERENCE))
    half_angle = math.atan(params.friction_scale * gripper.friction)
    max_width = gripper.stroke - 2.0 * params.stroke_margin
    pairs = cand[antipodal_pairs(P[cand], N[cand], max_width, half_angle, params.min_width)]
    a, b = pairs[:, 0], pairs[:, 1]
    d = P[a] - P[b]
    width = np.linalg.norm(d, axis=1)
    x = d / np.maximum(width, 1e-300)[:, None]
    mid = 0.5 * (P[a] + P[b])
    prior = alignment(N[a], N[b], x, params) * pair_priors(mid, P[in_region], com, params)
    if len(pairs) > params.max_pairs:  # a whole mesh as the region: keep the likeliest pairs
        best = np.lexsort((mid[:, 2], mid[:, 1], mid[:, 0], -(metric[a] * metric[b] * prior)))[:params.max_pairs]
        best.sort()
        a, b, width, x, mid, prior = a[best], b[best], width[best], x[best], mid[best], prior[best]

    # approaches from above (q pairs × K orientations), then D depths each
    pi, ki, z = approaches_from_above(x, params.orientations, params.max_tilt)
    shallowest = gripper.finger_length / 2 - params.pad_margin
    deepest = tcp_depth(mid[pi, 2], frames(x[pi], z), gripper, table_z, params.table_clearance)
    ok = deepest <= shallowest
    pi, ki, z, deepest = pi[ok], ki[ok], z[ok], deepest[ok]
    D = params.depths
    span = shallowest - deepest
    depth = (deepest[:, None] + span[:, None] * (np.arange(D) / max(D - 1, 1))[None]).ravel()
    di = np.tile(np.arange(D), len(pi))
    keep = (di == 0) | (np.repeat(span, D) > 1e-9)  # a one-point depth range is one pose
    pi, ki, z = np.repeat(pi, D)[keep], np.repeat(ki, D)[keep], np.repeat(z, D, axis=0)[keep]
    di, depth = di[keep], depth[keep]

    # LoCoMo of each contact against its pad: the pad's own shift is along the tcp's z
    f_z = finger_shift(gripper, depth)
    ca, cb = a[pi], b[pi]
    pads = pad_metric(shift[ca], z, f_z, sigma) * pad_metric(shift[cb], z, f_z, sigma)
    score = pads * prior[pi] * -z[:, 2]  # the last factor: cos of the approach's tilt
    m = mid[pi]
    order = np.lexsort((di, ki, m[:, 2], m[:, 1], m[:, 0], -score))
    pi, z, depth = pi[order], z[order], depth[order]
    return Candidates(x=x[pi], z=z, origin=mid[pi] - depth[:, None] * z, a=ca[order], b=cb[order],
                      width=width[pi], score=score[order])


def _near_copy(contacts: np.ndarray, approach: np.ndarray, kept_contacts: np.ndarray, kept_approach: np.ndarray,
               separation: float, min_cos: float) -> bool:
    """Whether a grasp (contacts (2, 3), approach (3,)) nearly repeats a kept one: both
    contacts within `separation`, either finger on either contact (the hand is
    symmetric), and approaches within acos(min_cos)."""
    same = (np.linalg.norm(kept_contacts - contacts, axis=2) < separation).all(1)
    swapped = (np.linalg.norm(kept_contacts - contacts[::-1], axis=2) < separation).all(1)
    return bool(((same | swapped) & (kept_approach @ approach > min_cos)).any())


def select(cand: Candidates, cloud: Cloud, obstacles: CollisionCloud, gripper: GripperModel,
           params: PlanParams) -> np.ndarray:
    """(G,) int64 indices into `cand` of the grasps kept, best first: the open gripper,
    swept back along the approach to the pre-grasp, clear of the cloud; the closing pads
    meeting nothing before the contacts; no near-copy of a better grasp.

    obstacles : the cloud prepared for the box tests
    """
    swept_lo, swept_hi = folded_boxes(gripper, gripper.stroke, margin=params.box_margin,
                                      sweep=gripper.pregrasp_distance)
    min_cos = math.cos(math.pi / params.orientations)
    kept: list[int] = []
    kept_contacts = np.zeros((params.max_grasps, 2, 3))
    kept_approach = np.zeros((params.max_grasps, 3))
    tested = 0
    for s in range(0, len(cand), ROUND):
        idx = np.arange(s, min(s + ROUND, len(cand)))
        close_lo, close_hi = closing_boxes(gripper, cand.width[idx], params.contact_tolerance,
                                           params.box_margin)
        # closing boxes first: they reject most
        lo = np.concatenate([close_lo, np.broadcast_to(swept_lo, (len(idx),) + swept_lo.shape)], axis=1)
        hi = np.concatenate([close_hi, np.broadcast_to(swept_hi, (len(idx),) + swept_hi.shape)], axis=1)
        free = ~obstacles.hits(cand.mesh_from_tcp(idx), lo, hi)
        tested += len(idx)
        for c in idx[free]:
            contacts = cloud.points[[cand.a[c], cand.b[c]]]
            n = len(kept)
            if n and params.min_separation > 0.0 and _near_copy(
                    contacts, cand.z[c], kept_contacts[:n], kept_approach[:n], params.min_separation, min_cos):
                continue
            kept_contacts[n], kept_approach[n] = contacts, cand.z[c]
            kept.append(int(c))
            if len(kept) >= params.max_grasps:
                break
        if len(kept) >= params.max_grasps:
            break
    log.debug("plan: %d candidate poses, %d tested, %d kept", len(cand), tested, len(kept))
    return np.asarray(kept, np.int64)


def plan_grasps(vertices, faces, region=None, *, table_z: float = 0.0, gripper: GripperModel = GRIPPER,
                params: PlanParams = PlanParams(), why: list | None = None) -> GraspSet:
    """Ranked LoCoMo grasps of the parallel gripper on a mesh resting on a table.

    vertices : (n, 3) float64 and faces : (m, 3) int64, in the mesh frame (z up; the table
    is the plane z = table_z); region : (n,) bool vertex mask, or None for the whole mesh.
    Returns a GraspSet (pipeline/grasp.py), best first, in the mesh frame; each grasp's
    contact_vertices (nearest mesh vertex of each contact) lie in `region`. An empty
    region or no feasible grasp gives an empty set, and appends the reason to `why` (a
    list, when given: what a user sees beside "0 grasps"); bad input raises InvalidInputError.
    Deterministic, and independent of the order of vertices and faces (up to the
    contact_vertices indices, which follow the vertices).
    """
    def none(reason: str) -> GraspSet:
        log.info("plan: %s; no grasps", reason)
        if why is not None:
            why.append(reason)
        return GraspSet.empty()

    V, F, region, table_z = _check_inputs(vertices, faces, region, table_z, gripper, params)
    if region is not None and not region.any():
        return none("the region is empty")
    cloud = sample_cloud(V, F, params.voxel)
    if len(cloud) < 2:
        return none(f"the surface gives fewer than 2 points at the {1000 * params.voxel:g} mm voxel")
    nearest = cKDTree(V).query(cloud.points)[1].astype(np.int64)
    in_region = np.ones(len(cloud), bool) if region is None else region[nearest]
    if region is not None and params.region_margin > 0 and not region.all():
        # well inside: no vertex outside the region within the margin of the contact
        clearance = cKDTree(V[~region]).query(cloud.points, k=1)[0]
        in_region &= clearance >= params.region_margin
    if not in_region.any():
        return none("no surface point lies inside the region" + (
            f" at {1000 * params.region_margin:g} mm or more from its border" if params.region_margin > 0 else ""))
    shift = zero_moment_shift(cloud.points, gripper.contact_radius)
    com = centre_of_mass(cloud)
    cand = candidate_poses(cloud, shift, in_region, com, table_z, gripper, params)
    if len(cand) == 0:
        return none(f"no antipodal pair of contacts in the region within the gripper's "
                    f"{1000 * gripper.stroke:g} mm stroke, reachable from above the table")
    obstacles = CollisionCloud.build(cloud.points, [c * params.voxel for c in COARSE_CELLS])
    k = select(cand, cloud, obstacles, gripper, params)
    log.info("plan: %d cloud points, %d in the region, %d candidate poses, %d grasps",
             len(cloud), int(in_region.sum()), len(cand), len(k))
    if len(k) == 0:
        return none(f"all {len(cand)} candidate poses collide with the object or the table")
    a, b = cand.a[k], cand.b[k]
    P, N = cloud.points, cloud.normals
    return GraspSet(
        mesh_from_tcp=cand.mesh_from_tcp(k),
        contacts=np.stack([P[a], P[b]], axis=1),
        contact_normals=np.stack([N[a], N[b]], axis=1),
        contact_vertices=np.stack([nearest[a], nearest[b]], axis=1),
        width=cand.width[k],
        score=cand.score[k],
    )


def approach_poses(grasps: GraspSet, gripper: GripperModel = GRIPPER) -> dict[str, np.ndarray]:
    """The straight approach and lift of each grasp, in the grasp set's frame:
    {"pregrasp", "grasp", "postgrasp"}, each (G, 4, 4) float64. The pre-grasp stands
    gripper.pregrasp_distance back along the tcp's -z, the post-grasp is lifted
    gripper.lift_height along the frame's +z (the mesh frame is z up)."""
    T = grasps.mesh_from_tcp
    return {"pregrasp": pregrasp_pose(T, gripper.pregrasp_distance), "grasp": np.array(T),
            "postgrasp": postgrasp_pose(T, gripper.lift_height)}
