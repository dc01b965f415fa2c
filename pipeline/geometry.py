"""Primitives of triangle meshes shared by the dataset, the mesh stage, the matcher and
the simulator. Pure and vectorized; vertices (n, 3) float64, faces (m, 3) int64.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse import csgraph


def unique_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undirected edges and how many faces use each one.

    faces : (m, 3) int64
    returns (edges (e, 2) int64 sorted per row, counts (e,) int64)
    """
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    edges, counts = np.unique(e, axis=0, return_counts=True)
    return edges, counts


def is_closed(faces: np.ndarray) -> bool:
    """Every undirected edge in exactly two faces (orientation not checked)."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    keys = np.sort(e[:, 0] * (int(f.max()) + 1) + e[:, 1])  # one int64 per edge: faster than unique(axis=0)
    starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1], True])
    return bool((np.diff(starts) == 2).all())


def vertex_adjacency(n_vertices: int, faces: np.ndarray, lengths: np.ndarray | None = None):
    """Symmetric (n, n) CSR matrix of the mesh edges; entries are 1 or the edge lengths."""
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
