"""Primitives of triangle meshes shared by the dataset, the mesh stage, the matcher and
the simulator. Pure and vectorized numpy/scipy; vertices (n, 3) float64, faces (m, 3) int64.

Each primitive lives here once: half-edges and undirected edges, closedness and
orientation checks, Euler characteristic and genus, vertex adjacency, normals, areas,
volume, angles, the weighted Kabsch fit. Mesh surgery (cutting, repairing, flipping,
relaxing) is in `meshops`.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph

from pipeline.errors import InvalidInputError

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1


def half_edges(faces: np.ndarray, order: str = "face") -> np.ndarray:
    """Directed edges of the faces, each face giving (f0, f1), (f1, f2), (f2, f0).

    faces : (m, 3) int
    order : "face": rows 3f, 3f + 1, 3f + 2 are face f's (half-edge h lies in face h // 3
            and starts at its corner h % 3); "corner": all first edges, then all second,
            then all third (half-edge h lies in face h % m and starts at corner h // m).
    returns (3m, 2), the faces' dtype. The twin of (a, b) in a closed, consistently
    oriented mesh is the half-edge (b, a).
    """
    faces = np.asarray(faces)
    if order == "face":
        return faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    if order == "corner":
        return np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    raise ValueError(f"order must be 'face' or 'corner', got {order!r}")


def unique_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges and how many faces use each one.

    faces : (m, 3) int64
    returns (edges (e, 2) int64 sorted per row and lexicographically, counts (e,) int64)
    """
    e = np.sort(half_edges(faces), axis=1)
    edges, counts = np.unique(e, axis=0, return_counts=True)
    return edges, counts


def _edge_use(faces: np.ndarray, directed: bool) -> np.ndarray:
    """(k,) int64: how many half-edges each distinct edge has (directed: each (a, b); else
    each {a, b}), edges in increasing code order. One int64 code per edge, a * n + b:
    faster than np.unique(axis=0)."""
    f = np.asarray(faces, dtype=np.int64)
    if f.size == 0:
        return np.zeros(0, dtype=np.int64)
    e = half_edges(f)
    if not directed:
        e = np.sort(e, axis=1)
    keys = np.sort(e[:, 0] * (int(f.max()) + 1) + e[:, 1])
    starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1], True])
    return np.diff(starts)


def is_closed(faces: np.ndarray) -> bool:
    """Every undirected edge in exactly two faces (orientation not checked).

    faces : (m, 3) int; no faces: True (no edge is open)."""
    return bool((_edge_use(faces, directed=False) == 2).all())


def has_boundary(faces: np.ndarray) -> bool:
    """Some undirected edge is used by one face only (faces (m, 3) int). An edge in
    three or more faces is non-manifold, not boundary: a mesh can be neither closed nor
    bounded."""
    return bool((_edge_use(faces, directed=False) == 1).any())


def is_winding_consistent(faces: np.ndarray) -> bool:
    """No directed edge is used twice: two faces sharing an edge traverse it in opposite
    directions (faces (m, 3) int; a non-manifold edge in three faces fails too)."""
    return bool((_edge_use(faces, directed=True) == 1).all())


def is_watertight(faces: np.ndarray) -> bool:
    """Closed and consistently oriented: each undirected edge in exactly two faces, once
    in each direction (faces (m, 3) int). No faces: False.

    Tested as: every directed edge once, and the set of directed edges equal to the set
    of their reverses (so a degenerate face (a, a, b) does not by itself fail it).
    """
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        return False
    he = half_edges(f)
    n = int(f.max()) + 1
    fwd = np.sort(he[:, 0] * n + he[:, 1])
    if (fwd[1:] == fwd[:-1]).any():
        return False  # a directed edge twice: flipped face or non-manifold edge
    return bool(np.array_equal(fwd, np.sort(he[:, 1] * n + he[:, 0])))


def euler_characteristic(n_vertices: int, faces: np.ndarray, *, closed: bool = False) -> int:
    """V - E + F of a mesh with n_vertices vertices and faces (m, 3) int.

    closed=False counts the distinct undirected edges; closed=True is for a caller that
    knows every edge lies in exactly two faces, so E = 3F / 2 and no edge is counted
    (on an open mesh that is an estimate, 3F // 2 rounded down).
    """
    n_faces = len(faces)
    n_edges = (3 * n_faces) // 2 if closed else len(unique_edges(faces)[0])
    return int(n_vertices) - n_edges + n_faces


def genus(n_vertices: int, faces: np.ndarray, *, closed: bool = False) -> int:
    """(2 - chi) // 2 for the Euler characteristic chi (`euler_characteristic`): the
    number of handles of a closed, connected, orientable surface."""
    return (2 - euler_characteristic(n_vertices, faces, closed=closed)) // 2


def vertex_adjacency(n_vertices: int, faces: np.ndarray, lengths: np.ndarray | None = None):
    """Symmetric (n, n) CSR matrix of the mesh edges, canonical (sorted indices, no
    duplicates): entry (a, b) for every undirected edge {a, b} of `unique_edges`.

    faces   : (m, 3) int64
    lengths : None, entries 1.0; or (e,) float64 per edge of `unique_edges(faces)[0]`
    returns scipy.sparse csr_matrix, float64
    """
    edges, _ = unique_edges(faces)
    w = np.ones(len(edges)) if lengths is None else lengths
    m = sparse.coo_matrix((w, (edges[:, 0], edges[:, 1])), shape=(n_vertices, n_vertices))
    return (m + m.T).tocsr()


def n_components(n_vertices: int, faces: np.ndarray) -> int:
    """Number of connected components of the vertex-edge graph (isolated vertices count)."""
    return int(csgraph.connected_components(vertex_adjacency(n_vertices, faces), directed=False)[0])


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m, 3) float64 area-weighted (unnormalized, length = 2·area) face normals."""
    v, f = vertices, faces
    return np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) float64 unit vertex normals, area-weighted from the faces."""
    fn = face_normals(vertices, faces)
    vn = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m,) float64 triangle areas."""
    return 0.5 * np.linalg.norm(face_normals(vertices, faces), axis=1)


def surface_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    return float(face_areas(vertices, faces).sum())


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume in m³; positive when faces are counter-clockwise seen from outside."""
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def orient_outward(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, bool]:
    """(faces (m, 3) int64, flipped): a closed mesh's faces reversed if its volume is
    negative. An open mesh's volume sign means nothing, so it is returned unchanged."""
    f = np.asarray(faces, dtype=np.int64)
    if is_closed(f) and signed_volume(vertices, f) < 0:
        return np.ascontiguousarray(f[:, ::-1]), True
    return f, False


def corner_angles(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(k,) angles at p of triangles (p, q, r), each (k, 3)."""
    u, w = q - p, r - p
    cos = np.einsum("ij,ij->i", u, w) / (np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1) + 1e-300)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def triangle_angles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m, 3) float64: interior angles in radians at the three corners of every face."""
    p = vertices[faces]
    return np.stack([corner_angles(p[:, i], p[:, (i + 1) % 3], p[:, (i + 2) % 3]) for i in range(3)], axis=1)


def grid_samples(V: np.ndarray, F: np.ndarray, spacing: float) -> np.ndarray:
    """(s, 3) float64 deterministic samples of a surface: the vertices, then on every
    triangle a barycentric grid whose sub-edges are <= spacing (V (n, 3), F (m, 3))."""
    tri = V[F]
    longest = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
    out = [V]
    n_sub = np.clip(np.ceil(longest / spacing).astype(int), 1, 256)
    for n in np.unique(n_sub):
        if n < 2:
            continue
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = (i + j) <= n
        a, b = i[keep] / n, j[keep] / n
        w = np.stack([1 - a - b, a, b], axis=1)  # (k, 3)
        t = tri[n_sub == n]  # (m, 3, 3)
        out.append(np.einsum("kc,mcd->mkd", w, t).reshape(-1, 3))
    return np.concatenate(out)


# Below this ratio of the second to the first singular value the points lie on a line
# (or a point) and the rotation about that line is not determined by them.
_DEGENERATE = 1e-10


def kabsch(P, Q, weights=None) -> np.ndarray:
    """(4, 4) float64 T minimizing Σ_i w_i ‖R P_i + t − Q_i‖², R a proper rotation.

    P, Q    : (n, 3) float64, row i of P corresponds to row i of Q; n >= 3
    weights : (n,) float64 >= 0 (None: all 1)

    The SVD solution with its reflection fix: when the best orthogonal map would be a
    reflection (det −1, e.g. for mirrored input), the last singular direction is flipped,
    which gives the best *rotation*; det(R) is +1 always.
    """
    P = np.asarray(P, dtype=np.float64)
    Q = np.asarray(Q, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape != Q.shape:
        raise InvalidInputError(f"kabsch needs two (n, 3) arrays of one shape, got {P.shape} and {Q.shape}")
    if len(P) < 3:
        raise InvalidInputError(f"kabsch needs at least 3 point pairs, got {len(P)}")
    if not (np.isfinite(P).all() and np.isfinite(Q).all()):
        raise InvalidInputError("kabsch: points contain NaN or infinite coordinates")
    w = np.ones(len(P)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (len(P),) or not np.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
        raise InvalidInputError(f"kabsch weights must be ({len(P)},) finite, >= 0, not all 0")
    w = w / w.sum()
    p_mean, q_mean = w @ P, w @ Q
    H = (P - p_mean).T @ ((Q - q_mean) * w[:, None])  # (3, 3) cross-covariance
    U, s, Vt = np.linalg.svd(H)
    if s[1] <= _DEGENERATE * max(s[0], 1e-300):
        raise InvalidInputError("kabsch: the points are collinear (or coincide); the rotation is undetermined")
    d = np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = q_mean - R @ p_mean
    return T
