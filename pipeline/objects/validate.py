"""Geometric checks on triangle meshes, reusable for the dataset and for user meshes.

Every function is pure and vectorized; none of them modifies its inputs. Units are
metres. The main ones:

- `self_intersections`: pairs of faces that cross each other (exact segment/triangle
  tests on AABB-overlapping candidate pairs).
- `edge_manifold_report`: watertightness and orientation consistency from the edge use.
- `near_contacts`: vertex pairs close in space but far apart along the surface (what a
  depth scan would merge).
- `support_margin`: how far the centre of mass projects inside the support polygon.
- `rigid_residual`: mean vertex displacement after the best rigid (Kabsch) alignment.
- `min_width`: an upper bound on the minimum width of a point set (gripper fit).
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
from scipy.spatial import ConvexHull, QhullError, cKDTree

from pipeline.geometry import (  # noqa: F401  (part of this module's checks)
    is_closed,
    is_winding_consistent,
    n_components,
    signed_volume,
    triangle_angles,
    unique_edges,
    vertex_adjacency,
)

#: Bump when a check's result changes for the same input.
VERSION = 1

#: Relative tolerance of the segment/triangle test; touching within it is not crossing.
_EPS = 1e-9


def edge_manifold_report(faces: np.ndarray) -> dict:
    """Watertightness and winding consistency from edge use.

    A closed, consistently oriented 2-manifold uses every undirected edge by exactly two
    faces, and every directed edge exactly once.

    faces : (m, 3) int64
    returns {"watertight": bool (`is_closed`), "winding_consistent": bool
    (`is_winding_consistent`)}
    """
    return {"watertight": is_closed(faces), "winding_consistent": is_winding_consistent(faces)}


def center_of_mass(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(3,) float64: centre of mass of the enclosed solid at uniform density."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    return (vol[:, None] * (a + b + c) / 4.0).sum(0) / vol.sum()


def _segment_hits_triangle(p0, p1, a, b, c) -> np.ndarray:
    """(k,) bool: segment p0→p1 crosses triangle abc (Möller–Trumbore, strict interior).

    All inputs (k, 3) float64. Parallel (coplanar) configurations count as no hit; the
    dataset never produces them and a user mesh with coplanar overlaps is caught by other
    checks (zero-area or duplicate faces).
    """
    d = p1 - p0
    e1, e2 = b - a, c - a
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    scale = np.linalg.norm(d, axis=1) * np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
    ok = np.abs(det) > _EPS * (scale + 1e-300)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = p0 - a
    u = inv * np.einsum("ij,ij->i", s, h)
    q = np.cross(s, e1)
    v = inv * np.einsum("ij,ij->i", d, q)
    t = inv * np.einsum("ij,ij->i", e2, q)
    tol = 1e-9
    return ok & (u > -tol) & (v > -tol) & (u + v < 1 + tol) & (t > tol) & (t < 1 - tol)


def candidate_face_pairs(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(k, 2) int64 face pairs (i < j) whose axis-aligned bounding boxes overlap.

    Centroids of two intersecting triangles lie within the sum of their circumradii
    about the centroid, so a KD-tree ball query with twice the largest such radius finds
    every candidate; the AABB test then prunes it.
    """
    p = vertices[faces]
    cen = p.mean(1)
    rad = np.linalg.norm(p - cen[:, None], axis=2).max()
    pairs = cKDTree(cen).query_pairs(2.0 * rad, output_type="ndarray")
    if len(pairs) == 0:
        return pairs.reshape(0, 2).astype(np.int64)
    lo, hi = p.min(1), p.max(1)
    i, j = pairs[:, 0], pairs[:, 1]
    overlap = np.all((lo[i] <= hi[j]) & (lo[j] <= hi[i]), axis=1)
    return pairs[overlap].astype(np.int64)


def self_intersections(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(k, 2) int64: pairs of faces that intersect other than along shared vertices/edges.

    vertices : (n, 3) float64
    faces    : (m, 3) int64

    Pairs sharing an edge are skipped (a fold across an edge is not a crossing). Pairs
    sharing one vertex are tested with the edge opposite that vertex, which is where their
    intersection segment must end if they cross. Disjoint pairs get all six
    edge/triangle tests.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    pairs = candidate_face_pairs(vertices, faces)
    if len(pairs) == 0:
        return pairs
    fa, fb = faces[pairs[:, 0]], faces[pairs[:, 1]]
    shared = (fa[:, :, None] == fb[:, None, :])  # (k, 3, 3)
    n_shared = shared.any(2).sum(1)
    hit = np.zeros(len(pairs), dtype=bool)

    # No shared vertex: six edge-triangle tests.
    sel = np.flatnonzero(n_shared == 0)
    if len(sel):
        A, B = vertices[fa[sel]], vertices[fb[sel]]
        h = np.zeros(len(sel), dtype=bool)
        for T, S in ((A, B), (B, A)):
            for k in range(3):
                h |= _segment_hits_triangle(S[:, k], S[:, (k + 1) % 3], T[:, 0], T[:, 1], T[:, 2])
        hit[sel] = h

    # One shared vertex: the opposite edge of each against the other triangle.
    sel = np.flatnonzero(n_shared == 1)
    if len(sel):
        ia = np.argmax(shared[sel].any(2), axis=1)  # corner of fa that is shared
        ib = np.argmax(shared[sel].any(1), axis=1)
        r = np.arange(len(sel))
        A, B = vertices[fa[sel]], vertices[fb[sel]]
        h = _segment_hits_triangle(
            A[r, (ia + 1) % 3], A[r, (ia + 2) % 3], B[:, 0], B[:, 1], B[:, 2]
        ) | _segment_hits_triangle(B[r, (ib + 1) % 3], B[r, (ib + 2) % 3], A[:, 0], A[:, 1], A[:, 2])
        hit[sel] = h
    return pairs[hit]


def near_contacts(
    vertices: np.ndarray, faces: np.ndarray, *, eps: float = 0.005, geodesic_min: float = 0.02
) -> np.ndarray:
    """(k, 2) int64 vertex pairs closer than `eps` in space but farther than `geodesic_min`
    along the mesh edges: places where two distinct surface regions nearly touch.

    Graph distance over edges bounds the geodesic from above, so a pair reported here
    may in rare cases be geodesically closer; a pair not reported is surely fine.
    """
    pairs = cKDTree(vertices).query_pairs(eps, output_type="ndarray").astype(np.int64)
    if len(pairs) == 0:
        return pairs.reshape(0, 2)
    n = len(vertices)
    # Most close pairs are within two rings; drop those cheaply before any Dijkstra.
    adj = vertex_adjacency(n, faces) + sparse.identity(n, format="csr")
    ring2 = (adj @ adj).tocsr()
    far = np.asarray(ring2[pairs[:, 0], pairs[:, 1]]).ravel() == 0
    pairs = pairs[far]
    if len(pairs) == 0:
        return pairs
    edges, _ = unique_edges(faces)
    lengths = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
    graph = vertex_adjacency(n, faces, lengths)
    sources, inverse = np.unique(pairs[:, 0], return_inverse=True)
    dist = np.empty(len(pairs))
    for start in range(0, len(sources), 256):
        chunk = sources[start : start + 256]
        d = csgraph.dijkstra(graph, directed=False, indices=chunk, limit=geodesic_min * 1.01)
        rows = np.flatnonzero((inverse >= start) & (inverse < start + len(chunk)))
        dist[rows] = d[inverse[rows] - start, pairs[rows, 1]]
    return pairs[dist > geodesic_min]


def min_distance(points_a: np.ndarray, points_b: np.ndarray) -> float:
    """Smallest Euclidean distance between two point sets, (k, 3) and (l, 3), in metres."""
    return float(cKDTree(points_b).query(points_a, k=1)[0].min())


def support_margin(
    vertices: np.ndarray, faces: np.ndarray, *, contact_height: float = 0.001
) -> float:
    """Signed distance (m) from the centre of mass's projection to the boundary of the
    support polygon (convex hull of the vertices with z < contact_height, z = 0 being the
    table). Positive inside: the object rests stably. −inf when the contacts span no area.
    """
    contacts = vertices[vertices[:, 2] < vertices[:, 2].min() + contact_height, :2]
    try:
        hull = ConvexHull(contacts)
    except (QhullError, ValueError):
        return -np.inf
    com = center_of_mass(vertices, faces)[:2]
    # Hull equations: normal·x + offset <= 0 inside; the margin is the smallest slack.
    return float(-(hull.equations[:, :2] @ com + hull.equations[:, 2]).max())


def rigid_residual(reference: np.ndarray, moved: np.ndarray) -> float:
    """Mean vertex displacement (m) of `moved` after its best rigid alignment onto
    `reference` (Kabsch, no scaling). Both (n, 3) float64, vertex-aligned.
    """
    ca, cb = reference.mean(0), moved.mean(0)
    a, b = reference - ca, moved - cb
    u, _, vt = np.linalg.svd(b.T @ a)
    d = np.sign(np.linalg.det(u @ vt))
    rot = u @ np.diag([1.0, 1.0, d]) @ vt
    return float(np.linalg.norm(b @ rot - a, axis=1).mean())


def min_width(points: np.ndarray) -> float:
    """Width (m) of a point set (k, 3) across its narrowest convex-hull facet normal.

    This is an upper bound on the true minimum width, so "min_width ≤ w" proves that a
    parallel gripper opened to w can close across the set along that normal.
    """
    hull = ConvexHull(points)
    proj = hull.equations[:, :3] @ points[hull.vertices].T
    return float((proj.max(1) - proj.min(1)).min())
