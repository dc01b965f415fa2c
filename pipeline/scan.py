"""The scan stage: a depth camera on the iiwa's wrist looks at the object from a set of
viewpoints; the views are back-projected with the camera pose from forward kinematics
(as a real robot knows it), stitched in the robot base frame, cropped to the workspace,
cleared of the table (whose plane the robot knows), down-sampled, and given normals
oriented towards the cameras that saw each point.

Nothing here reads the object's pose or the segmentation to decide anything: the object
pose only places the body in the simulator, and the segmentation mask only feeds a
diagnostic (`stats["object_point_fraction"]`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial import cKDTree

from pipeline.errors import EmptyInputError, InvalidInputError, UnreachableError
from pipeline.objects import ObjectParams
from pipeline.params import param
from pipeline.sim import camera as cam
from pipeline.sim import constants as C
from pipeline.sim import robot as R
from pipeline.sim.body import placement
from pipeline.sim.scene import Scene, as_mesh
from pipeline.sim.transforms import look_at
from pipeline.types import PointCloud

log = logging.getLogger(__name__)

VERSION = 1

# A stream id mixed into the trial seed for the depth noise (placement has its own).
_DEPTH_STREAM = 0x5CA7


@dataclass(frozen=True)
class Viewpoint:
    """A camera position on a hemisphere around the look-at point.

    azimuth_deg   : about the vertical, 0 = +x (away from the robot), 90 = +y
    elevation_deg : above the table plane
    distance      : m, camera to the look-at point
    """

    azimuth_deg: float
    elevation_deg: float
    distance: float

    def camera_position(self, target=C.SCAN_LOOK_AT) -> np.ndarray:
        """(3,) float64 camera position in the base frame."""
        a, e = np.radians(self.azimuth_deg), np.radians(self.elevation_deg)
        offset = np.array([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)])
        return np.asarray(target, dtype=np.float64) + self.distance * offset


def view_plan(n: int = 15) -> tuple[Viewpoint, ...]:
    """The first `n` of the protocol's viewpoints (constants.SCAN_VIEWS, 15 at most)."""
    if not 1 <= n <= len(C.SCAN_VIEWS):
        raise InvalidInputError(f"views must be between 1 and {len(C.SCAN_VIEWS)}, got {n}")
    return tuple(Viewpoint(*v) for v in C.SCAN_VIEWS[:n])


@dataclass(frozen=True, eq=False)
class ViewRecord:
    """What happened at one viewpoint.

    index                   : position in the view plan
    viewpoint               : the Viewpoint asked for
    reached                 : the arm got there (IK checked by FK, no contact)
    reason                  : why not, when not reached (None when reached)
    target_base_from_camera : (4, 4) the camera pose asked for (with the roll chosen)
    base_from_camera        : (4, 4) the camera pose by FK (None when not reached)
    intrinsics              : (3, 3) K, OpenCV convention; image width x height
    joints                  : (7,) float64 arm joints (rad) used (None when not reached)
    position_error          : m, FK vs asked camera position (best IK answer)
    rotation_error          : rad, FK vs asked camera orientation
    camera_position         : (3,) base frame (FK when reached, else the asked one)
    depth                   : (H, W) float32 noisy depth z (m), 0 = no return; None
                              when not reached
    n_points                : points of this view left after crop and table removal
    """

    index: int
    viewpoint: Viewpoint
    reached: bool
    reason: str | None
    target_base_from_camera: np.ndarray
    base_from_camera: np.ndarray | None
    intrinsics: np.ndarray
    width: int
    height: int
    joints: np.ndarray | None
    position_error: float
    rotation_error: float
    camera_position: np.ndarray
    depth: np.ndarray | None
    n_points: int = 0


@dataclass(frozen=True, eq=False)
class ScanResult:
    """A stitched scan.

    cloud            : PointCloud in the base frame, outward normals (towards the cameras)
    views            : one ViewRecord per planned view, reached or not, in plan order
    intrinsics       : (3, 3) K shared by all views; width, height in pixels
    base_from_object : (4, 4) the placement used (ground truth: evaluation and logging only)
    seed             : the trial seed (placement and depth noise)
    timings          : seconds per step: scene, ik, render, backproject, filter,
                       downsample, normals, total
    stats            : counts and diagnostics (see `scan`)
    """

    cloud: PointCloud
    views: tuple
    intrinsics: np.ndarray
    width: int
    height: int
    base_from_object: np.ndarray
    seed: int | None
    timings: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)

    @property
    def unreachable(self) -> tuple:
        """The ViewRecords the arm could not reach (each with its reason)."""
        return tuple(v for v in self.views if not v.reached)


def _reach_view(scene: Scene, index: int, viewpoint: Viewpoint, target, K, width, height):
    """Try the rolls in turn; returns (ViewRecord without depth, joints or None)."""
    eye = viewpoint.camera_position(target)
    best = None
    reasons = []
    for roll in C.SCAN_ROLLS_DEG:
        asked = look_at(eye, target, roll=np.radians(roll))
        sol = R.solve_ik(scene.client, scene.robot, asked, frame="camera")
        if best is None or sol.position_error < best[1].position_error:
            best = (asked, sol)
        if not sol.reached:
            reasons.append(
                f"roll {roll:+.0f}: IK {1e3 * sol.position_error:.1f} mm / "
                f"{np.degrees(sol.rotation_error):.1f} deg off"
            )
            continue
        R.set_arm_joints(scene.client, scene.robot, sol.joints)
        bodies = [scene.table] + ([scene.object.body] if scene.object is not None else [])
        contacts = R.robot_contacts(scene.client, scene.robot, bodies, margin=C.SCAN_CLEARANCE)
        if contacts:
            names = {scene.table: "table"}
            what = ", ".join(f"{link}-{names.get(b, 'object')}" for link, b in contacts[:3])
            reasons.append(f"roll {roll:+.0f}: collision {what}")
            continue
        base_from_camera = R.link_pose(scene.client, scene.robot, "camera")
        record = ViewRecord(
            index=index, viewpoint=viewpoint, reached=True, reason=None,
            target_base_from_camera=asked, base_from_camera=base_from_camera,
            intrinsics=K, width=width, height=height, joints=sol.joints,
            position_error=sol.position_error, rotation_error=sol.rotation_error,
            camera_position=base_from_camera[:3, 3].copy(), depth=None,
        )
        return record, sol.joints
    asked, sol = best
    record = ViewRecord(
        index=index, viewpoint=viewpoint, reached=False,
        reason="unreachable: " + "; ".join(reasons),
        target_base_from_camera=asked, base_from_camera=None,
        intrinsics=K, width=width, height=height, joints=None,
        position_error=sol.position_error, rotation_error=sol.rotation_error,
        camera_position=eye, depth=None,
    )
    return record, None


def _noisy(depth: np.ndarray, rng: np.random.Generator, noise: bool) -> np.ndarray:
    """Depth noise (sigma = a + b z^2, along the ray) and the sensor's range limits."""
    z = depth.astype(np.float64)
    valid = z > 0
    if noise:
        z[valid] += C.depth_sigma(z[valid]) * rng.standard_normal(int(valid.sum()))
    z[(z < C.CAMERA_MIN_RANGE) | (z > C.CAMERA_MAX_RANGE)] = 0.0
    return z.astype(np.float32)


def voxel_downsample(points: np.ndarray, view_dirs: np.ndarray, voxel: float):
    """Average points (n, 3) and unit view directions (n, 3) per voxel of size `voxel`.

    Returns (points (m, 3), view directions (m, 3) unit, counts (m,) int64), voxels in
    lexicographic order of their integer coordinates (deterministic).
    """
    ijk = np.floor(points / voxel).astype(np.int64)
    ijk -= ijk.min(axis=0)
    dims = ijk.max(axis=0) + 1
    # one int64 per voxel, ordered like its (i, j, k): a 1-D unique is much faster
    keys = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    _, inverse, counts = np.unique(keys, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    m = len(counts)
    out = np.zeros((m, 3))
    dirs = np.zeros((m, 3))
    for k in range(3):
        out[:, k] = np.bincount(inverse, weights=points[:, k], minlength=m)
        dirs[:, k] = np.bincount(inverse, weights=view_dirs[:, k], minlength=m)
    out /= counts[:, None]
    dirs /= np.maximum(np.linalg.norm(dirs, axis=1, keepdims=True), 1e-12)
    return out, dirs, counts


def estimate_normals(points: np.ndarray, view_dirs: np.ndarray, k: int = 16) -> np.ndarray:
    """Unit normals (n, 3) by PCA of the k nearest neighbours, flipped to face view_dirs."""
    k = min(k, len(points))
    _, nbr = cKDTree(points).query(points, k=k)
    nbr = nbr.reshape(len(points), -1)
    local = points[nbr] - points[nbr].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", local, local)
    _, vecs = np.linalg.eigh(cov)
    normals = vecs[:, :, 0]
    flip = np.einsum("ij,ij->i", normals, view_dirs) < 0
    normals[flip] *= -1
    return normals


def scan(
    obj,
    *,
    views=15,
    seed: int | None = 0,
    width: int = C.CAMERA_WIDTH,
    height: int = C.CAMERA_HEIGHT,
    base_from_object: np.ndarray | None = None,
    depth_noise: bool = True,
    voxel: float = C.SCAN_VOXEL,
    min_views: int | None = None,
    target=C.SCAN_LOOK_AT,
) -> ScanResult:
    """Scan an object (ObjectInstance or Mesh in its object frame) lying on the table.

    Per view: the camera pose (look-at from the viewpoint, the first roll of
    SCAN_ROLLS_DEG the arm reaches without coming within SCAN_CLEARANCE of table or
    object) is solved by IK and checked by FK; TinyRenderer gives exact depth, to which
    the noise model adds sigma(z) = a + b z^2 along the ray (seeded by seed and view);
    depth outside [CAMERA_MIN_RANGE, CAMERA_MAX_RANGE] is no return. Pixels less than
    max(TABLE_CUT_MIN, TABLE_CUT_SIGMAS * sigma_h) above the known table plane are table
    (sigma_h: the depth noise projected on the plane normal along the pixel's ray; no
    segmentation mask is used); the rest are back-projected with the FK camera pose and
    cropped to the workspace box. Stitched: voxel means (SCAN_VOXEL), voxels with fewer
    than 4 neighbours within 2.5 voxels dropped (table noise), PCA normals (16
    neighbours) turned towards the mean direction to the cameras that saw the voxel.

    Parameters
    ----------
    obj              : ObjectInstance, Mesh, or None (an empty table)
    ----------
    views            : number of protocol viewpoints (first n of 15) or a sequence of
                       Viewpoint
    seed             : trial seed: the placement (None/0 = nominal) and the depth noise
    base_from_object : overrides the placement from the seed
    depth_noise      : False renders exact depth (tests)
    voxel            : m, down-sampling voxel
    min_views        : fewer reached views raise UnreachableError (default
                       min(MIN_VIEWS, number of views))

    Raises EmptyInputError when nothing is left above the table in the workspace, and
    UnreachableError when too few views are reachable. Unreached views are in
    `views` (reached=False, with the reason), never dropped.

    stats: n_views, n_reached, n_raw (depth returns), n_workspace (above the table and
    inside the workspace box), n_voxels, n_outliers (isolated voxels removed), n_points,
    object_point_fraction (simulation-only diagnostic: the share of kept raw points that
    the renderer says lie on the object).
    """
    t_start = time.perf_counter()
    timings = dict.fromkeys(
        ("scene", "ik", "render", "backproject", "filter", "downsample", "normals"), 0.0
    )
    mesh = None if obj is None else as_mesh(obj)
    plan = view_plan(views) if isinstance(views, (int, np.integer)) else tuple(views)
    if not plan or not all(isinstance(v, Viewpoint) for v in plan):
        raise InvalidInputError("views must be an int or a non-empty sequence of Viewpoint")
    if width < 16 or height < 16:
        raise InvalidInputError(f"image size must be at least 16 x 16, got {width} x {height}")
    if base_from_object is None:
        base_from_object = placement(seed)
    K = C.camera_intrinsics(width, height)
    target = np.asarray(target, dtype=np.float64)
    lo, hi = np.asarray(C.WORKSPACE_MIN), np.asarray(C.WORKSPACE_MAX)
    rays_cam = cam.pixel_rays(K, width, height).reshape(-1, 3)

    t = time.perf_counter()
    records = []
    kept_points, kept_dirs, on_object = [], [], []
    n_raw = n_ws = 0
    with Scene(mesh, base_from_object=base_from_object, gravity=False) as scene:
        timings["scene"] += time.perf_counter() - t
        object_id = scene.object.body if scene.object is not None else None
        for i, vp in enumerate(plan):
            t = time.perf_counter()
            record, joints = _reach_view(scene, i, vp, target, K, width, height)
            timings["ik"] += time.perf_counter() - t
            if joints is None:
                log.warning("view %d %s: %s", i, vp, record.reason)
                records.append(record)
                continue
            t = time.perf_counter()
            R.set_arm_joints(scene.client, scene.robot, joints)
            depth_true, seg = cam.render(scene.client, record.base_from_camera, K, width, height)
            timings["render"] += time.perf_counter() - t

            t = time.perf_counter()
            rng = np.random.default_rng([_DEPTH_STREAM, int(seed or 0), i])
            depth = _noisy(depth_true, rng, depth_noise)
            z = depth.reshape(-1).astype(np.float64)
            base_from_camera = record.base_from_camera
            ray_base = rays_cam @ base_from_camera[:3, :3].T  # (HW, 3), camera z = 1
            height_above = base_from_camera[2, 3] + z * ray_base[:, 2] - C.TABLE_TOP_Z
            # Table: below a few sigma of the height noise (depth noise times the ray's
            # rise per unit depth), decided per pixel before back-projecting anything.
            sigma_h = C.depth_sigma(z) * np.abs(ray_base[:, 2])
            cut = np.maximum(C.TABLE_CUT_MIN, C.TABLE_CUT_SIGMAS * sigma_h)
            valid = z > 0
            n_raw += int(valid.sum())
            pix = np.flatnonzero(valid & (height_above > cut))
            points = base_from_camera[:3, 3] + z[pix, None] * ray_base[pix]
            timings["backproject"] += time.perf_counter() - t

            t = time.perf_counter()
            inside = np.all((points >= lo) & (points <= hi), axis=1)
            points, pix = points[inside], pix[inside]
            n_ws += len(points)
            view_dir = record.camera_position - points
            view_dir /= np.linalg.norm(view_dir, axis=1, keepdims=True)
            kept_points.append(points)
            kept_dirs.append(view_dir)
            if object_id is not None:
                on_object.append(seg.reshape(-1)[pix] == object_id)
            timings["filter"] += time.perf_counter() - t
            records.append(replace(record, depth=depth, n_points=len(points)))
            log.info("view %d az %.0f el %.0f d %.2f: %d points", i, vp.azimuth_deg,
                     vp.elevation_deg, vp.distance, len(points))

    n_reached = sum(r.reached for r in records)
    needed = min(C.MIN_VIEWS, len(plan)) if min_views is None else min_views
    if n_reached < needed:
        why = "; ".join(f"view {r.index}: {r.reason}" for r in records if not r.reached)
        raise UnreachableError(
            f"only {n_reached} of {len(plan)} scan views are reachable (need {needed}): {why}"
        )
    points = np.concatenate(kept_points) if kept_points else np.zeros((0, 3))
    if len(points) == 0:
        raise EmptyInputError(
            f"the scan saw nothing above the table in the workspace "
            f"({n_reached} views, {n_raw} depth returns, none above the table inside the "
            f"workspace box {tuple(lo)}..{tuple(hi)}): is there an object on the table?"
        )
    dirs = np.concatenate(kept_dirs)

    t = time.perf_counter()
    vox, vox_dirs, _ = voxel_downsample(points, dirs, voxel)
    # Isolated voxels are table noise that survived the cut (a 4-sigma tail): drop
    # voxels with fewer than 4 neighbours within 2.5 voxels.
    counts = cKDTree(vox).query_ball_point(vox, 2.5 * voxel, return_length=True)
    keep = counts > 4
    n_outliers = int((~keep).sum())
    vox, vox_dirs = vox[keep], vox_dirs[keep]
    timings["downsample"] += time.perf_counter() - t
    if len(vox) < 16:
        raise EmptyInputError(
            f"the scan saw almost nothing above the table ({len(vox)} points after "
            "down-sampling): is there an object on the table?"
        )

    t = time.perf_counter()
    normals = estimate_normals(vox, vox_dirs)
    timings["normals"] += time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_start
    stats = {
        "n_views": len(plan),
        "n_reached": n_reached,
        "n_raw": int(n_raw),
        "n_workspace": int(n_ws),
        "n_voxels": int(len(vox) + n_outliers),
        "n_outliers": n_outliers,
        "n_points": int(len(vox)),
        "object_point_fraction": float(np.concatenate(on_object).mean()) if on_object else 0.0,
    }
    log.info("scan: %d/%d views, %d points; %s", n_reached, len(plan), len(vox),
             ", ".join(f"{k} {v:.2f}s" for k, v in timings.items()))
    return ScanResult(
        cloud=PointCloud(vox, normals),
        views=tuple(records),
        intrinsics=K,
        width=width,
        height=height,
        base_from_object=np.asarray(base_from_object, dtype=np.float64).copy(),
        seed=seed,
        timings=timings,
        stats=stats,
    )


@dataclass(frozen=True)
class ScanParams(ObjectParams):
    """The scan stage's question: which shape, how many of the protocol's viewpoints, and
    the trial seed (its placement on the table and the depth noise; 0 = nominal)."""

    views: int = param(len(C.SCAN_VIEWS), lo=1, hi=len(C.SCAN_VIEWS), help="scan viewpoints (the paper's 15)")
    seed: int = param(0, lo=0, help="trial seed: placement on the table and depth noise (0 = nominal)")
