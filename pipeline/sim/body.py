"""Object bodies: placement on the table, convex decomposition, the PyBullet body.

The collision shape is a set of convex hulls (PyBullet collides convex shapes only for a
moving body); the visual shape is the exact mesh, so the camera renders the true surface.
`convex_decomposition` is slow-ish and pure: `workers` caches its `ConvexParts`
(`to_arrays` / `from_arrays`) and passes it back in.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError

from pipeline.errors import InvalidInputError
from pipeline.geometry import grid_samples, signed_volume
from pipeline.meshops import raycasting_scene
from pipeline.sim import constants as C
from pipeline.sim.scratch import scratch_file
from pipeline.sim.transforms import (
    from_pose,
    invert,
    make_transform,
    to_pose,
    transform_points,
    yaw_transform,
)
from pipeline.types import Mesh

log = logging.getLogger(__name__)

VERSION = 1

# A stream id mixed into the trial seed, so placement noise and depth noise of the same
# trial are independent random streams.
_PLACEMENT_STREAM = 0x91AC3


def placement(seed: int | None = None) -> np.ndarray:
    """base_from_object (4, 4) for a trial seed.

    Seed None or 0 is the nominal placement: the object frame's origin at
    OBJECT_NOMINAL_XY on the table top, no yaw. Any other seed (a non-negative int)
    shifts it by up to PLACEMENT_MAX_SHIFT per axis and turns it by up to
    PLACEMENT_MAX_YAW_DEG about the vertical, uniformly; the same seed gives the same
    matrix on every machine (NumPy's PCG64 stream).
    """
    x0, y0 = C.OBJECT_NOMINAL_XY
    if seed is None or seed == 0:
        return yaw_transform(0.0, (x0, y0, C.TABLE_TOP_Z))
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InvalidInputError(f"seed must be a non-negative int or None, got {seed!r}")
    rng = np.random.default_rng([_PLACEMENT_STREAM, int(seed)])
    dx, dy = rng.uniform(-C.PLACEMENT_MAX_SHIFT, C.PLACEMENT_MAX_SHIFT, size=2)
    yaw = np.radians(rng.uniform(-C.PLACEMENT_MAX_YAW_DEG, C.PLACEMENT_MAX_YAW_DEG))
    return yaw_transform(yaw, (x0 + dx, y0 + dy, C.TABLE_TOP_Z))


# --- convex decomposition ----------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ConvexParts:
    """A union of convex hulls approximating a solid, in the mesh's own frame.

    hulls      : tuple of (k_i, 3) float64 hull vertex arrays
    max_bulge  : m, the largest distance by which a hull sticks out of the true surface
                 (measured on samples of the hull surfaces)
    volume_ratio : sum of hull volumes / mesh volume (>= ~1; overlap and bulge add)
    """

    hulls: tuple
    max_bulge: float
    volume_ratio: float

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays for an .npz: vertices (N, 3) float64, offsets (H + 1,) int64, stats (2,)."""
        offsets = np.cumsum([0] + [len(h) for h in self.hulls]).astype(np.int64)
        return {
            "vertices": np.concatenate(self.hulls).astype(np.float64),
            "offsets": offsets,
            "stats": np.array([self.max_bulge, self.volume_ratio]),
        }

    @classmethod
    def from_arrays(cls, arrays) -> "ConvexParts":
        v, o = np.asarray(arrays["vertices"], np.float64), np.asarray(arrays["offsets"])
        stats = np.asarray(arrays["stats"], np.float64)
        hulls = tuple(v[o[i] : o[i + 1]] for i in range(len(o) - 1))
        return cls(hulls=hulls, max_bulge=float(stats[0]), volume_ratio=float(stats[1]))


def _hull_surface_samples(points: np.ndarray, hull: ConvexHull) -> np.ndarray:
    """Points on the hull's faces (vertices, edge mid-points, centroids, 1/3 points)."""
    tri = points[hull.simplices]  # (m, 3, 3)
    w = np.array(
        [[1 / 3, 1 / 3, 1 / 3], [0.5, 0.5, 0], [0, 0.5, 0.5], [0.5, 0, 0.5],
         [2 / 3, 1 / 6, 1 / 6], [1 / 6, 2 / 3, 1 / 6], [1 / 6, 1 / 6, 2 / 3]]
    )
    return np.concatenate([points[hull.vertices], np.einsum("kc,mcd->mkd", w, tri).reshape(-1, 3)])


_NEIGHBOURS = np.array(
    [(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) > (0, 0, 0)]
)


class _CellGraph:
    """Points binned into cubic cells, cells 26-connected: connected pieces of subsets.

    Two points are connected when their cells touch, which they always do when closer
    than the cell size and never when farther apart than 2 * sqrt(3) cells.
    """

    def __init__(self, points: np.ndarray, cell: float):
        ijk = np.floor(points / cell).astype(np.int64)
        ijk -= ijk.min(0) - 1
        dims = ijk.max(0) + 2
        keys = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
        cells, self.point_cell = np.unique(keys, return_inverse=True)
        cell_ijk = np.stack(np.unravel_index(cells, dims), axis=1)
        rows, cols = [], []
        for offset in _NEIGHBOURS:
            nb = cell_ijk + offset
            nb_keys = (nb[:, 0] * dims[1] + nb[:, 1]) * dims[2] + nb[:, 2]
            pos = np.minimum(np.searchsorted(cells, nb_keys), len(cells) - 1)
            hit = cells[pos] == nb_keys
            rows.append(np.flatnonzero(hit))
            cols.append(pos[hit])
        self.rows, self.cols = np.concatenate(rows), np.concatenate(cols)
        self.n_cells = len(cells)

    def components(self, idx: np.ndarray) -> list[np.ndarray]:
        """Split point indices `idx` into their connected pieces (sorted index arrays)."""
        if len(idx) < 2:
            return [idx]
        present = np.zeros(self.n_cells, dtype=bool)
        present[self.point_cell[idx]] = True
        keep = present[self.rows] & present[self.cols]
        m = self.n_cells
        graph = coo_matrix((np.ones(int(keep.sum())), (self.rows[keep], self.cols[keep])), shape=(m, m))
        k, labels = connected_components(graph, directed=False)
        point_label = labels[self.point_cell[idx]]
        uniq = np.unique(point_label)
        if len(uniq) == 1:
            return [idx]
        return [idx[point_label == u] for u in uniq]


def _hull(points: np.ndarray):
    try:
        return ConvexHull(points)
    except (QhullError, ValueError):
        return None


def convex_decomposition(
    mesh: Mesh,
    *,
    tolerance: float = 0.0015,
    max_parts: int = 96,
    gap: float = 0.005,
) -> ConvexParts:
    """Approximate convex decomposition by recursive plane splits (deterministic).

    The solid is represented by points: a barycentric grid on the surface (spacing
    ~gap / 4) and a grid inside (which only serves to connect the surface through the
    solid). A part's hull (of its surface points) is accepted when no sample of the
    hull's surface lies more than `tolerance` (m) outside the true surface; otherwise the
    part is cut in two by the plane (through the median, along one of its principal
    axes at least half as long as the longest) that minimises the two hulls' volumes,
    and each half is split into its connected pieces, so parts of the object at least
    `gap` apart never share a hull.
    Neighbouring halves share the points within one sample spacing of the cut, so their
    hulls overlap instead of leaving a slit. The worst part is split first, up to
    `max_parts`.

    mesh : watertight Mesh (its own frame); returns ConvexParts in that frame.
    """
    import open3d as o3d

    V, F = mesh.vertices, mesh.faces
    if len(F) < 4:
        raise InvalidInputError("convex_decomposition needs a closed mesh (>= 4 faces)")
    volume = abs(signed_volume(V, F))
    if volume <= 0:
        raise InvalidInputError("convex_decomposition needs a closed mesh with a volume")
    rays = raycasting_scene(V, F)

    def occupied(p):
        return rays.compute_occupancy(o3d.core.Tensor(p.astype(np.float32))).numpy() > 0.5

    def outside_distance(p):
        """Distance outside the surface (0 inside); closest-point queries only outside."""
        out = ~occupied(p)
        d = np.zeros(len(p))
        if out.any():
            d[out] = rays.compute_distance(o3d.core.Tensor(p[out].astype(np.float32))).numpy()
        return d

    # Cells of gap / 4: points in touching cells are < 0.87 gap apart, so parts `gap`
    # apart stay separate; samples spaced below a cell stay connected.
    cell = gap / 4.0
    spacing = 0.9 * cell
    surface = grid_samples(V, F, spacing=spacing)
    lo, hi = V.min(0), V.max(0)
    axes = [np.arange(lo[i] + spacing / 2, hi[i], spacing) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inside = grid[occupied(grid)] if len(grid) else np.zeros((0, 3))
    points = np.concatenate([surface, inside])
    n_surface = len(surface)
    graph = _CellGraph(points, cell)

    def make_part(idx):
        on_surface = idx[idx < n_surface]
        hull_points = points[on_surface] if len(on_surface) >= 4 else points[idx]
        hull = _hull(hull_points)
        if hull is None:
            return (idx, None, 0.0, 0.0)
        bulge = float(outside_distance(_hull_surface_samples(hull_points, hull)).max())
        return (idx, hull_points[hull.vertices].copy(), bulge, float(hull.volume))

    parts = [make_part(c) for c in graph.components(np.arange(len(points)))]
    final = [False] * len(parts)  # parts that cannot be split further
    while len(parts) < max_parts:
        open_parts = [i for i in range(len(parts)) if not final[i] and parts[i][2] > tolerance]
        if not open_parts:
            break
        worst = max(open_parts, key=lambda i: parts[i][2])
        idx = parts[worst][0]
        if len(idx) < 16:
            final[worst] = True
            continue
        P = points[idx]
        centred = P - P.mean(0)
        _, _, principal = np.linalg.svd(centred[:: max(1, len(P) // 4096)], full_matrices=False)
        best = None
        spans = [float(np.ptp(centred @ axis)) for axis in principal]
        for axis, span in zip(principal, spans):
            if span < 0.5 * max(spans):
                continue  # slicing a flat part across its thickness never makes it convex
            s = centred @ axis
            cut = float(np.median(s))
            below, above = s <= cut, s > cut
            if min(below.sum(), above.sum()) < 8:
                continue
            # the split heuristic only ranks planes: a strided subset is enough
            vol = 0.0
            for half in (below, above):
                h = _hull(P[half][:: max(1, int(half.sum()) // 2048)])
                vol += h.volume if h is not None else 0.0
            if best is None or vol < best[0]:
                best = (vol, s, cut)
        if best is None:
            final[worst] = True
            continue
        _, s, cut = best
        new = []
        for half in (idx[s <= cut + spacing], idx[s > cut - spacing]):
            new.extend(make_part(c) for c in graph.components(half))
        parts[worst : worst + 1] = new
        final[worst : worst + 1] = [False] * len(new)
    parts = [p for p in parts if p[1] is not None]
    hulls = tuple(p[1] for p in parts)
    ratio = sum(p[3] for p in parts) / volume
    max_bulge = max(p[2] for p in parts)
    log.info("convex decomposition: %d hulls, max bulge %.2f mm, volume ratio %.3f",
             len(hulls), 1e3 * max_bulge, ratio)
    return ConvexParts(hulls=hulls, max_bulge=max_bulge, volume_ratio=float(ratio))


# --- the PyBullet body -------------------------------------------------------------


@dataclass(frozen=True)
class ObjectBody:
    """An object in a PyBullet client.

    body            : PyBullet body id
    mass            : kg
    com_from_object : (4, 4), the object frame in the body's frame (centre of mass,
                      principal axes of inertia)
    """

    body: int
    mass: float
    com_from_object: np.ndarray


def mass_properties(mesh: Mesh, density: float) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass kg, centre of mass (3,) in the mesh frame, inertia (3, 3) about it)."""
    import trimesh

    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    volume = tm.volume
    if not np.isfinite(volume) or volume <= 0:
        raise InvalidInputError(
            "object mesh has no positive volume (not closed, or faces point inwards)"
        )
    tm.density = density
    return float(tm.mass), np.asarray(tm.center_mass), np.asarray(tm.moment_inertia)


def _write_hulls_obj(path: str, hulls) -> None:
    # PyBullet's OBJ loader makes one convex shape per "o" group, from the vertices its
    # faces use, so each hull is written with its triangles.
    with open(path, "w") as f:
        base = 1
        for i, h in enumerate(hulls):
            hv = np.asarray(h)
            tri = ConvexHull(hv).simplices
            f.write(f"o hull_{i}\n")
            f.writelines(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in hv)
            f.writelines(f"f {a + base} {b + base} {c + base}\n" for a, b, c in tri)
            base += len(hv)


def create_object_body(
    client: int,
    mesh: Mesh,
    base_from_object: np.ndarray,
    *,
    parts: ConvexParts | None = None,
    density: float = C.OBJECT_DENSITY,
    color=(0.8, 0.55, 0.3, 1.0),
) -> ObjectBody:
    """Add `mesh` as a dynamic body at `base_from_object`.

    Collision: the convex `parts` (from `convex_decomposition`); None uses the single
    convex hull of the mesh, which is enough for a scan (nothing touches the object)
    but not for grasping. Visual: the exact mesh. Mass and inertia from `density`.
    Friction per the protocol (docs/architecture.md, "Protocol"): lateral 1.0, spinning
    0.05, friction anchors.
    """
    import pybullet as pb

    mass, com, inertia = mass_properties(mesh, density)
    moments, axes = np.linalg.eigh(inertia)
    if np.linalg.det(axes) < 0:
        axes[:, 0] *= -1
    # The body frame is the principal frame (centre of mass, principal axes): PyBullet
    # reports and resets a base by its inertial frame, so making the two coincide keeps
    # base_from_object = pose reported @ com_from_object exact.
    com_from_object = make_transform(axes.T, -axes.T @ com)
    V_com = transform_points(com_from_object, mesh.vertices)
    if parts is None:
        collision = pb.createCollisionShape(
            pb.GEOM_MESH, vertices=V_com.tolist(), physicsClientId=client
        )
    else:
        with scratch_file(".obj", "hulls_") as path:
            _write_hulls_obj(path, [transform_points(com_from_object, h) for h in parts.hulls])
            collision = pb.createCollisionShape(pb.GEOM_MESH, fileName=path, physicsClientId=client)
    visual = pb.createVisualShape(
        pb.GEOM_MESH,
        vertices=V_com.tolist(),
        indices=mesh.faces.reshape(-1).tolist(),
        rgbaColor=list(color),
        physicsClientId=client,
    )
    base_from_com = base_from_object @ invert(com_from_object)
    position, orientation = to_pose(base_from_com)
    body = pb.createMultiBody(
        baseMass=mass,
        baseCollisionShapeIndex=collision,
        baseVisualShapeIndex=visual,
        basePosition=position,
        baseOrientation=orientation,
        physicsClientId=client,
    )
    pb.changeDynamics(
        body,
        -1,
        localInertiaDiagonal=moments.tolist(),
        lateralFriction=C.LATERAL_FRICTION,
        spinningFriction=C.SPINNING_FRICTION,
        frictionAnchor=1,
        physicsClientId=client,
    )
    return ObjectBody(body=body, mass=mass, com_from_object=com_from_object)


def object_pose(client: int, obj: ObjectBody) -> np.ndarray:
    """base_from_object (4, 4) of the body now (after simulation, say)."""
    import pybullet as pb

    position, orientation = pb.getBasePositionAndOrientation(obj.body, physicsClientId=client)
    return from_pose(position, orientation) @ obj.com_from_object
