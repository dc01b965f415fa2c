"""The mesh stage: screened Poisson reconstruction of a scanned cloud, closed at the
table, decimated to a fixed vertex count, in canonical vertex order.

Steps (`reconstruct`):

1. Screened Poisson (Open3D, one thread: deterministic), depth from the object's size and
   the point spacing (finest cell <= 1.5 median spacings: depth 8-9 for the 2 mm scan of
   a 0.2-0.45 m object, fine enough for a 20 mm cable), in a cube 1.5x the samples'.
2. Non-manifold edges and vertices split, so the small closed bubbles Poisson leaves
   around noise come apart; the largest closed piece is kept.
3. Instead of density trimming (which opens holes), the surface is intersected with a
   box (manifold3d's exact boolean, each cut capped flat): its floor `clip_height` above
   the known table plane (the camera never sees the underside, and Poisson balloons
   below the table), its walls `box_margin` outside the cloud's bounding box (Poisson
   balloons out of faces seen only at grazing angles, like a pipe end facing away from
   every reachable view). The cap is triangulated with holes, so a ring lying on the
   table keeps its hole. The result stays closed.
4. Vertices farther than `fair_reach` voxels from every sample (extrapolated surface
   inside the box) move to a harmonic membrane spanned by the supported ones: topology
   unchanged, so still closed.
5. Quadric decimation to `n_vertices` (aimed within +-0.5 %), then edge flips on near-flat regions and
   a tangential relaxation back onto the dense surface (no slivers).
6. Canonical vertex and face order (docs/architecture.md, "Conventions"): equal inputs
   give byte-equal meshes.

Ground truth helpers at the end (`nearest_template_vertex`, `reconstruction_error`) are
for evaluation only (docs/architecture.md, "Conventions").
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import sys
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from pipeline.objects import MESH_VERTICES
from pipeline.params import Params, param
from pipeline.errors import EmptyInputError, InvalidInputError, ReconstructionError
from pipeline.sim import constants as C
from pipeline.geometry import (
    euler_characteristic,
    face_areas,
    genus,
    has_boundary,
    is_watertight,
    signed_volume,
    surface_area,
    triangle_angles,
)
from pipeline.meshops import (
    canonical_order,
    largest_component,
    clip_to_box,
    split_nonmanifold,
    connected_faces,
    merge_close_vertices,
    fair_unsupported,
    flip_edges,
    raycasting_scene,
    relax_vertices,
)
from pipeline.types import Mesh, PointCloud


#: The paper's mesh size: every scanned shape is decimated to this many vertices.
DEFAULT_VERTICES = MESH_VERTICES

log = logging.getLogger(__name__)

VERSION = 1

MIN_POINTS = 100
CLIP_HEIGHT = 0.003  # m above the table plane; above Poisson's fillet at the floor
# Screening weight (Open3D's default is 2): higher hugs the noise and grows handles
# (spurious genus on the pliers and the pipe at 4).
POINT_WEIGHT = 1.0
# Vertices farther than FAIR_REACH voxels (~1.4 median spacings) from every sample are
# unsupported: they go to a membrane spanned by the supported ones (see fair_unsupported).
FAIR_REACH = 2.0
# Poisson's cube over the samples' bounding cube. With Open3D's 1.1 the balloon under
# an open scan can reach the cube's walls, which leaves the surface open there; 1.5
# leaves it room (and a surface that is still open is redone in a larger cube). The
# depth is chosen for the cube actually used.
POISSON_SCALE = 1.5
# The surface is clipped to the cloud's bounding box grown by this much (m): Poisson
# balloons out of sparsely seen faces (a pipe end facing away from every reachable view).
BOX_MARGIN = 0.003


@dataclass(frozen=True, eq=False)
class MeshResult:
    """A reconstructed surface.

    mesh       : Mesh in the cloud's frame (the robot base frame), canonical order
    watertight : every edge shared by exactly two consistently oriented faces
    stats      : depth, spacing, n_points, poisson/cut/decimated vertex and face counts,
                 genus, n_components, min_angle_deg (min, p1), sliver_fraction
                 (faces with an angle < 10 deg), area, volume
    timings    : seconds: poisson, cut, clean, fair, decimate, improve, canonical, total
    """

    mesh: Mesh
    watertight: bool
    stats: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
# --- the stage ---------------------------------------------------------------------


def spacing_voxel(spacing: float) -> float:
    """The scan voxel a median nearest-neighbour spacing corresponds to (~1.4x)."""
    return 1.4 * spacing


def point_spacing(points: np.ndarray) -> float:
    """Median nearest-neighbour distance (m) of (n, 3) points."""
    d, _ = cKDTree(points).query(points, k=2)
    return float(np.median(d[:, 1]))


def choose_depth(points: np.ndarray, spacing: float, scale: float = 1.1) -> int:
    """Octree depth whose finest cell is no larger than 1.5 sample spacings.

    Poisson's cube is `scale` times the samples' bounding cube; a thin part (a 12 mm
    cable) needs cells of ~2-3 mm (~ the scan's voxel, which is 1.3-1.5 median
    nearest-neighbour spacings), so the spacing sets the depth: 8 for a 0.3-0.45 m
    object scanned at 2 mm, 7 for a 0.2 m one.
    """
    extent = float((points.max(0) - points.min(0)).max()) * scale
    depth = int(np.ceil(np.log2(max(extent / max(1.5 * spacing, 1e-5), 2.0))))
    return int(np.clip(depth, 5, 10))


def _decimate(V, F, n_vertices):
    """Quadric decimation to n_vertices: retries the face target (up to 6 times) until
    within +-0.5 %, else returns the closest try (the bench and tests check +-1 %)."""
    import open3d as o3d

    o3 = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F))
    # closed surface: V - E + F = chi and E = 3F/2, so F = 2 (V - chi)
    euler = euler_characteristic(len(V), F, closed=True)
    target = max(2 * (n_vertices - euler), 8)
    best = None
    for _ in range(6):
        out = o3.simplify_quadric_decimation(target_number_of_triangles=int(target))
        V2, F2 = np.asarray(out.vertices), np.asarray(out.triangles).astype(np.int64)
        V2, F2 = merge_close_vertices(V2, F2)
        err = len(V2) - n_vertices
        if best is None or abs(err) < abs(best[2]):
            best = (V2, F2, err)
        if abs(err) <= 0.01 * n_vertices * 0.5:
            break
        target -= 2 * err
    return best[0], best[1]


# PoissonRecon's own warning blocks: "[WARNING] FILE (Line N)" then indented lines
_NATIVE_WARNING = re.compile(r"^\[WARNING\][^\n]*\n((?:[ \t]+[^\n]*\n?)*)", re.M)


@contextlib.contextmanager
def _native_warnings_to_log():
    """PoissonRecon prints warnings ("Extract bad average roots: 3") to the process's stderr
    from C++, past Open3D's verbosity level: they reached a user mid-progress. fd 2 is
    captured for the call; its warning blocks go to this module's log at DEBUG, and
    anything else written there meanwhile goes back to stderr."""
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no fd 2 (a daemon): nothing to keep clean
        yield
        return
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        try:
            yield
        finally:  # also when the call raises: what it wrote may say why
            try:
                sys.stderr.flush()
            finally:
                os.dup2(saved, 2)
                os.close(saved)
            captured.seek(0)
            text = captured.read().decode(errors="replace")
            for block in _NATIVE_WARNING.finditer(text):
                log.debug("PoissonRecon: %s", " ".join(block.group(1).split()))
            rest = _NATIVE_WARNING.sub("", text)
            if rest:
                os.write(2, rest.encode())


def reconstruct(
    cloud: PointCloud,
    *,
    n_vertices: int = DEFAULT_VERTICES,
    depth: int | None = None,
    table_z: float | None = C.TABLE_TOP_Z,
    clip_height: float = CLIP_HEIGHT,
    point_weight: float = POINT_WEIGHT,
    scale: float = POISSON_SCALE,
    fair_reach: float = FAIR_REACH,
    box_margin: float = BOX_MARGIN,
    improve: bool = True,
) -> MeshResult:
    """Screened Poisson surface of an oriented cloud, closed and decimated.

    cloud      : PointCloud (base frame), outward normals
    n_vertices : decimation target (aimed within +-0.5 %; the closest of 6 tries)
    depth      : Poisson octree depth; None chooses it from the size and point spacing
    table_z    : the known table plane height; None skips the cut (a free-floating
                 cloud, e.g. a user's scan without table)
    Poisson runs single-threaded, which makes it deterministic; output order is then
    canonical (docs/architecture.md, "Conventions"), so equal inputs give byte-equal meshes.

    Raises EmptyInputError for fewer than MIN_POINTS points, ReconstructionError when
    no usable surface comes out.
    """
    import open3d as o3d

    t0 = time.perf_counter()
    timings = {}
    if not isinstance(cloud, PointCloud):
        raise InvalidInputError(f"reconstruct needs a PointCloud, got {type(cloud).__name__}")
    if not 50 <= n_vertices <= 200_000:
        raise InvalidInputError(f"n_vertices must be in [50, 200000], got {n_vertices}")
    if len(cloud.points) < MIN_POINTS:
        raise EmptyInputError(
            f"the cloud has {len(cloud.points)} points; a surface needs at least {MIN_POINTS}"
        )
    points, normals = cloud.points, cloud.normals
    spacing = point_spacing(cloud.points)
    if depth is not None and not 3 <= depth <= 12:
        raise InvalidInputError(f"depth must be in [3, 12], got {depth}")

    t = time.perf_counter()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(points)))
    pcd.normals = o3d.utility.Vector3dVector(np.array(normals))
    auto_depth = depth is None
    for attempt in range(3):
        if auto_depth:
            depth = choose_depth(points, spacing, scale)
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error), _native_warnings_to_log():
            surf, _density = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
                pcd, depth=depth, scale=scale, point_weight=point_weight, n_threads=1
            )
        V = np.asarray(surf.vertices, dtype=np.float64)
        F = np.asarray(surf.triangles, dtype=np.int64)
        if len(F) == 0:
            raise ReconstructionError("Poisson reconstruction produced no surface")
        V, F = split_nonmanifold(*merge_close_vertices(V, F))
        if not has_boundary(F):
            break
        log.info("Poisson surface open at its cube (scale %.2f); retrying larger", scale)
        scale *= 1.4
    timings["poisson"] = time.perf_counter() - t
    n_poisson = len(V)
    # Canonical order before anything order-sensitive (the cut's loop walk, the
    # decimation's queue), so the result depends on the geometry only.
    V, F = canonical_order(V, F)

    t = time.perf_counter()
    # The closed Poisson surface is the object plus Poisson's balloons and bubbles; the
    # largest closed piece carries the object.
    V, F = largest_component(V, F)
    # Nothing is below the table, and nothing of the object lies far outside the box of
    # what the cameras saw: cut Poisson's extrapolation off at those planes, capped.
    lo = cloud.points.min(axis=0) - box_margin
    hi = cloud.points.max(axis=0) + box_margin
    if table_z is not None:
        lo[2] = table_z + clip_height
    V, F, cut_method = clip_to_box(V, F, lo, hi)
    if len(F) == 0:
        raise ReconstructionError(
            "nothing of the reconstructed surface is left inside the scanned box "
            f"{np.round(lo, 3).tolist()}..{np.round(hi, 3).tolist()}"
        )
    timings["cut"] = time.perf_counter() - t

    t = time.perf_counter()
    V, F = split_nonmanifold(*merge_close_vertices(V, F))
    labels = connected_faces(F, len(V))
    n_components = int(labels.max()) + 1
    V, F = canonical_order(*largest_component(V, F, labels))
    n_cut = len(V)
    timings["clean"] = time.perf_counter() - t

    t = time.perf_counter()
    # cap vertices stay on their planes; the rest, where no sample is near, go to a membrane
    on_cap = (np.abs(V - lo) < 1e-7).any(axis=1) | (np.abs(V - hi) < 1e-7).any(axis=1)
    V, moved = fair_unsupported(V, F, cloud.points, reach=fair_reach * spacing_voxel(spacing),
                                fixed=on_cap)
    timings["fair"] = time.perf_counter() - t
    if len(V) < n_vertices:
        raise ReconstructionError(
            f"the reconstructed surface has {len(V)} vertices, fewer than the {n_vertices} "
            "asked for; the scan is too sparse"
        )

    t = time.perf_counter()
    dense = Mesh(V.copy(), F.copy())  # Mesh freezes its arrays
    V, F = _decimate(V, F, n_vertices)
    timings["decimate"] = time.perf_counter() - t

    # Quadric decimation leaves slivers on flat parts (the caps); flips there and a
    # tangential relaxation back onto the dense surface even the triangles out.
    t = time.perf_counter()
    if improve:
        F = flip_edges(V, F)
        V = relax_vertices(V, F, dense)
        F = flip_edges(V, F)
    timings["improve"] = time.perf_counter() - t

    t = time.perf_counter()
    V, F = canonical_order(V, F)
    timings["canonical"] = time.perf_counter() - t
    watertight = is_watertight(F)
    angles = np.degrees(triangle_angles(V, F).min(axis=1))
    timings["total"] = time.perf_counter() - t0
    stats = {
        "depth": int(depth),
        "scale": float(scale),
        "spacing": spacing,
        "n_points": int(len(cloud.points)),
        "n_poisson_vertices": int(n_poisson),
        "n_components_after_cut": n_components,
        "cut_method": cut_method,
        "n_cut_vertices": int(n_cut),
        "n_faired_vertices": int(moved.sum()),
        "n_vertices": int(len(V)),
        "n_faces": int(len(F)),
        "genus": genus(len(V), F, closed=True) if watertight else None,
        "min_angle_deg": float(angles.min()),
        "min_angle_p1_deg": float(np.percentile(angles, 1)),
        "sliver_fraction": float((angles < 10.0).mean()),
        "area": surface_area(V, F),
        "volume": signed_volume(V, F),
    }
    log.info("mesh: %d vertices, watertight %s, depth %d; %s", len(V), watertight, depth,
             ", ".join(f"{k} {v:.2f}s" for k, v in timings.items()))
    return MeshResult(mesh=Mesh(V, F), watertight=watertight, stats=stats, timings=timings)


# --- ground truth, for evaluation only (docs/architecture.md, "Conventions") -------


def nearest_template_vertex(mesh: Mesh, true_vertices_in_base_frame: np.ndarray) -> np.ndarray:
    """(n,) int64: for each vertex of `mesh`, the index of the nearest vertex of the true
    deformed object (its template vertices placed in the base frame, (N, 3)).

    Evaluation only: no deciding stage may read it.
    """
    true = np.asarray(true_vertices_in_base_frame, dtype=np.float64)
    if true.ndim != 2 or true.shape[1] != 3 or len(true) == 0:
        raise InvalidInputError(f"true vertices must have shape (N, 3), got {true.shape}")
    _, idx = cKDTree(true).query(mesh.vertices)
    return idx.astype(np.int64)


def _surface_distance(query: np.ndarray, target: Mesh) -> np.ndarray:
    import open3d as o3d

    scene = raycasting_scene(target.vertices, target.faces)
    # distances about the object's size; float32 is ~0.05 um at 0.6 m
    return scene.compute_distance(o3d.core.Tensor(query.astype(np.float32))).numpy().astype(np.float64)


def _area_samples(mesh: Mesh, n: int) -> np.ndarray:
    """Deterministic area-weighted surface samples (n, 3) (fixed-seed generator)."""
    t = mesh.vertices[mesh.faces]
    area = face_areas(mesh.vertices, mesh.faces)
    rng = np.random.default_rng(0)
    face = rng.choice(len(area), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    return np.einsum("nk,nkd->nd", w, t[face])


def reconstruction_error(mesh: Mesh, true_mesh_in_base_frame: Mesh, n_samples: int = 20000) -> dict:
    """How far a reconstruction is from the true surface (both in the base frame).

    mean, p95, max : distances from the reconstructed vertices to the true surface (m)
    hausdorff      : symmetric Hausdorff distance (m), from the reconstructed vertices
                     and the true vertices plus `n_samples` area samples of each surface
    *_frac         : the same as fractions of the true mesh's bounding-box diagonal
    bbox_diagonal  : m
    """
    true = true_mesh_in_base_frame
    d_rt = _surface_distance(np.concatenate([mesh.vertices, _area_samples(mesh, n_samples)]), true)
    d_v = d_rt[: mesh.n_vertices]
    d_tr = _surface_distance(np.concatenate([true.vertices, _area_samples(true, n_samples)]), mesh)
    diag = true.bbox_diagonal
    out = {
        "mean": float(d_v.mean()),
        "p95": float(np.percentile(d_v, 95)),
        "max": float(d_v.max()),
        "hausdorff": float(max(d_rt.max(), d_tr.max())),
        "true_to_reconstruction_mean": float(d_tr.mean()),
        "bbox_diagonal": diag,
    }
    for k in ("mean", "p95", "max", "hausdorff"):
        out[k + "_frac"] = out[k] / diag
    return out


@dataclass(frozen=True)
class MeshParams(Params):
    """The mesh stage's one choice: the decimation target (the paper's 3000 vertices)."""

    vertices: int = param(DEFAULT_VERTICES, lo=100, hi=200_000, help="vertices of the mesh (the paper's 3000)")
