"""Mesh surgery the mesh stage and the dataset are made of: topology repair, cutting and
capping, edge flips, relaxation, canonical order, and the Open3D raycasting scene of a
surface. Pure functions on (V (n, 3) float64, F (m, 3) int64); the primitives they build
on (edges, closedness, adjacency, normals) are in `pipeline.geometry`.
"""

from __future__ import annotations

import logging

import numpy as np
from scipy.spatial import cKDTree

from pipeline.geometry import (  # noqa: F401  (is_watertight, has_boundary: part of this module's API)
    corner_angles,
    face_normals,
    half_edges,
    has_boundary,
    is_watertight,
    vertex_adjacency,
    vertex_normals,
)
from pipeline.types import Mesh

log = logging.getLogger(__name__)

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1

CANONICAL_DECIMALS = 7  # 0.1 um: rounding of the vertex sort key


def canonical_order(V: np.ndarray, F: np.ndarray, decimals: int = CANONICAL_DECIMALS):
    """Vertices sorted lexicographically on rounded (x, y, z), faces remapped, each face
    rotated to start at its smallest index (orientation kept), faces sorted.

    Returns (V (n, 3) float64, F (m, 3) int64). Equal inputs up to vertex/face order give
    byte-equal outputs. Coincident vertices (split_nonmanifold makes them) are told apart
    by the centroid of their incident faces' centroids; only vertices equal in both keys
    keep their relative input order.
    """
    F = np.asarray(F, dtype=np.int64)
    key = np.round(V, decimals)
    fan = np.zeros((len(V), 3))
    np.add.at(fan, F.ravel(), np.repeat(V[F].mean(axis=1), 3, axis=0))
    fan = np.round(fan / np.maximum(np.bincount(F.ravel(), minlength=len(V)), 1)[:, None], decimals)
    order = np.lexsort((fan[:, 2], fan[:, 1], fan[:, 0], key[:, 2], key[:, 1], key[:, 0]))
    rank = np.empty(len(V), dtype=np.int64)
    rank[order] = np.arange(len(V))
    V2 = np.ascontiguousarray(V[order], dtype=np.float64)
    F2 = rank[F]
    shift = np.argmin(F2, axis=1)
    F2 = np.take_along_axis(F2, (shift[:, None] + np.arange(3)[None, :]) % 3, axis=1)
    F2 = F2[np.lexsort((F2[:, 2], F2[:, 1], F2[:, 0]))]
    return V2, np.ascontiguousarray(F2, dtype=np.int64)


def raycasting_scene(vertices: np.ndarray, faces: np.ndarray):
    """Open3D's RaycastingScene of one surface, for closest-point, distance and occupancy
    queries. Build it once, query it many times.

    vertices : (n, 3) float64, stored as float32 (~0.05 um at 0.6 m)
    faces    : (m, 3) int64, stored as int32
    returns open3d.t.geometry.RaycastingScene (queries take float32 o3d.core.Tensor points)
    """
    import open3d as o3d

    tm = o3d.t.geometry.TriangleMesh()
    tm.vertex.positions = o3d.core.Tensor(np.asarray(vertices).astype(np.float32))
    tm.triangle.indices = o3d.core.Tensor(np.asarray(faces).astype(np.int32))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(tm)
    return scene


def largest_component(V: np.ndarray, F: np.ndarray, labels: np.ndarray | None = None):
    """The connected piece with the most faces (ties: the first in face order).

    labels: the faces' `connected_faces` labels when the caller has them already."""
    labels = connected_faces(F, len(V)) if labels is None else labels
    keep = labels == int(np.argmax(np.bincount(labels)))
    return remove_unreferenced(V, F[keep])


def clip_to_box(V: np.ndarray, F: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Intersect a closed surface with the box [lo, hi], the cuts capped flat.

    Uses manifold3d's exact boolean on a valid closed manifold (robust where the surface
    grazes a cut plane); falls back to plane-by-plane `cut_and_cap` when manifold3d
    refuses the input. Returns (V, F, method).
    """
    import manifold3d as mf

    try:
        solid = mf.Manifold(mf.Mesh(vert_properties=V.astype(np.float32), tri_verts=F.astype(np.uint32)))
        valid = solid.status() == mf.Error.NoError
    except mf.ManifoldError:  # this manifold3d raises where older ones set status()
        valid = False
    if valid:
        box = mf.Manifold.cube(tuple(hi - lo)).translate(tuple(lo))
        out = (solid ^ box).to_mesh()
        V2 = np.asarray(out.vert_properties, dtype=np.float64)[:, :3]
        F2 = np.asarray(out.tri_verts, dtype=np.int64)
        return V2, F2, "manifold3d"
    planes = [((0, 0, 1.0), lo[2]), ((1.0, 0, 0), lo[0]), ((-1.0, 0, 0), -hi[0]),
              ((0, 1.0, 0), lo[1]), ((0, -1.0, 0), -hi[1]), ((0, 0, -1.0), -hi[2])]
    for normal, offset in planes:
        V, F = cut_and_cap(V, F, normal, offset)
        if len(F) == 0:
            break
        V, F = merge_close_vertices(V, F)
    return V, F, "planes"


def split_nonmanifold(V: np.ndarray, F: np.ndarray):
    """Duplicate vertices so that every vertex has one fan of faces and every edge at
    most two faces.

    Poisson leaves small closed bubbles touching the surface at an edge or a vertex;
    split apart, they become separate components and the largest-component step drops
    them (instead of their counting as handles). Corners (face, vertex) are joined when
    their faces share a manifold edge (two faces, opposite directions) through that
    vertex; each connected set of corners becomes one vertex. Returns (V, F).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    m = len(F)
    he = half_edges(F, order="corner")  # half-edge h belongs to face h % m; corners h (start) and next
    n = len(V)
    start_corner = np.arange(3 * m)  # corner index = i * m + f for vertex i of face f
    # corner of the half-edge's end vertex: (i + 1) % 3 of the same face
    end_corner = ((np.arange(3 * m) // m + 1) % 3) * m + np.arange(3 * m) % m
    key = he[:, 0] * n + he[:, 1]
    rkey = he[:, 1] * n + he[:, 0]
    und = np.minimum(key, rkey)
    _, inv, counts = np.unique(und, return_inverse=True, return_counts=True)
    # manifold edges: exactly two half-edges, opposite directions
    order = np.argsort(inv, kind="stable")
    pair_ok = counts == 2
    first = np.zeros(len(counts), dtype=np.int64)
    first[1:] = np.cumsum(counts)[:-1]
    h1 = order[first[pair_ok]]
    h2 = order[first[pair_ok] + 1]
    opposite = key[h1] == rkey[h2]
    h1, h2 = h1[opposite], h2[opposite]
    # h1 = (a -> b), h2 = (b -> a): join a's corners and b's corners
    rows = np.concatenate([start_corner[h1], end_corner[h1]])
    cols = np.concatenate([end_corner[h2], start_corner[h2]])
    G = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(3 * m, 3 * m))
    _, label = connected_components(G, directed=False)
    corner_vertex = F.T.reshape(-1)  # corner i * m + f -> F[f, i]
    # one new vertex per corner component; its position is its original vertex's
    uniq, new_index = np.unique(label, return_inverse=True)
    V2 = np.zeros((len(uniq), 3))
    V2[new_index] = V[corner_vertex]
    F2 = new_index.reshape(3, m).T.copy()
    return V2, F2


def connected_faces(F: np.ndarray, n_vertices: int) -> np.ndarray:
    """(m,) component label of each face (faces sharing a vertex are connected)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rows = np.repeat(np.arange(len(F)), 3)
    A = coo_matrix((np.ones(len(rows)), (rows, F.reshape(-1))), shape=(len(F), n_vertices))
    # face-vertex incidence: components of the bipartite graph
    from scipy.sparse import bmat

    G = bmat([[None, A], [A.T, None]])
    _, labels = connected_components(G, directed=False)
    return labels[: len(F)]


def remove_unreferenced(V: np.ndarray, F: np.ndarray):
    used = np.unique(F)
    remap = -np.ones(len(V), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return V[used], remap[F]


def merge_close_vertices(V: np.ndarray, F: np.ndarray, tol: float = 1e-9):
    """Merge vertices that round to the same point at `tol`, drop faces that collapse
    and duplicate faces."""
    key = np.round(V / tol).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    V2 = V[first]
    F2 = inverse[F]
    ok = (F2[:, 0] != F2[:, 1]) & (F2[:, 1] != F2[:, 2]) & (F2[:, 2] != F2[:, 0])
    F2 = F2[ok]
    # identical faces (same vertex cycle) and opposite duplicates (same set) both go
    srt = np.sort(F2, axis=1)
    _, idx, counts = np.unique(srt, axis=0, return_index=True, return_counts=True)
    keep = np.zeros(len(F2), dtype=bool)
    keep[idx[counts == 1]] = True
    return remove_unreferenced(V2, F2[keep])


def _plane_basis(normal: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal u, w spanning the plane with u x w = normal."""
    n = normal / np.linalg.norm(normal)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, n)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(n, u)])


def cut_and_cap(V: np.ndarray, F: np.ndarray, normal, offset: float):
    """Keep the part of a surface on the side {x : normal . x >= offset}, closing the cut
    with flat faces (facing -normal).

    The kept part should be closed apart from the cut; loops of the cut are triangulated
    in 2-D with holes (manifold3d's triangulator), so a ring lying on a cut plane gives
    an annulus. Returns (V, F).
    """
    import manifold3d

    normal = np.asarray(normal, dtype=np.float64)
    normal = normal / np.linalg.norm(normal)
    s = V @ normal - offset
    # vertices exactly on the plane are nudged off it, so cut points never coincide
    s = np.where(np.abs(s) < 1e-7, 1e-7, s)
    above = s > 0
    n_above = above[F].sum(axis=1)
    keep_F = [F[n_above == 3]]
    new_V = [V]
    edge_vertex: dict[tuple[int, int], int] = {}
    next_index = len(V)

    def cut_point(a, b):
        nonlocal next_index
        key = (a, b) if a < b else (b, a)
        if key not in edge_vertex:
            t = s[a] / (s[a] - s[b])
            p = V[a] + t * (V[b] - V[a])
            p -= (p @ normal - offset) * normal  # exactly on the plane
            new_V.append(p[None, :])
            edge_vertex[key] = next_index
            next_index += 1
        return edge_vertex[key]

    tris = []
    mixed = (n_above == 1) | (n_above == 2)
    for face, k in zip(F[mixed], n_above[mixed]):
        up = above[face]
        # rotate so the odd vertex (the lone one above, or the lone one below) is first
        odd = int(np.flatnonzero(up if k == 1 else ~up)[0])
        a, b, c = (int(face[(odd + i) % 3]) for i in range(3))
        ab, ac = cut_point(a, b), cut_point(a, c)
        if k == 1:
            tris.append((a, ab, ac))
        else:
            tris.append((ab, b, c))
            tris.append((ab, c, ac))
    if tris:
        keep_F.append(np.array(tris, dtype=np.int64))
    V2 = np.concatenate(new_V)
    F2 = np.concatenate(keep_F) if keep_F else np.zeros((0, 3), np.int64)
    if not edge_vertex:
        return remove_unreferenced(V2, F2) if len(F2) else (V2[:0], F2)
    # boundary half-edges lying on the plane form the cut loops
    # (corner order: where a vertex starts two boundary edges, `nxt` keeps the later one)
    he = half_edges(F2, order="corner")
    n = len(V2)
    codes = he[:, 0] * n + he[:, 1]
    boundary = he[~np.isin(codes, he[:, 1] * n + he[:, 0])]
    dist = np.abs(V2 @ normal - offset)
    boundary = boundary[(dist[boundary[:, 0]] < 1e-9) & (dist[boundary[:, 1]] < 1e-9)]
    nxt = dict(zip(boundary[:, 0].tolist(), boundary[:, 1].tolist()))
    loops, seen = [], set()
    for start in sorted(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen and v in nxt:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        if v == start and len(loop) >= 3:
            loops.append(np.array(loop, dtype=np.int64))
    if loops:
        basis = _plane_basis(normal)
        polys = [V2[lp] @ basis.T for lp in loops]
        tri = np.asarray(manifold3d.triangulate(polys), dtype=np.int64)
        flat = np.concatenate(loops)
        cap = flat[tri][:, ::-1]  # reversed: the cap faces -normal, edges opposite the walls
        F2 = np.concatenate([F2, cap])
    return remove_unreferenced(V2, F2)


def fair_unsupported(V: np.ndarray, F: np.ndarray, samples: np.ndarray, reach: float,
                     fixed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Replace the parts of a surface that no sample supports by a membrane.

    Where the scan has no points (a pipe's end face seen only at grazing angles), Poisson
    extrapolates and can balloon out by centimetres; trimming those vertices would open
    holes. Instead every vertex farther than `reach` (m) from all `samples` (n, 3) --
    and not in `fixed` ((V,) bool) -- is moved to the harmonic (uniform-Laplacian)
    membrane spanned by the supported vertices around it. Topology is untouched, so a
    closed surface stays closed. Returns (new V, (V,) bool mask of the moved vertices).
    """
    from scipy.sparse import diags
    from scipy.sparse.linalg import spsolve

    d, _ = cKDTree(samples).query(V, distance_upper_bound=reach)
    free = ~np.isfinite(d)
    if fixed is not None:
        free &= ~fixed
    if not free.any() or free.all():
        return V, free
    A = vertex_adjacency(len(V), F)
    L = diags(np.asarray(A.sum(axis=1)).ravel()) - A
    idx_free = np.flatnonzero(free)
    idx_fix = np.flatnonzero(~free)
    L_ff = L[idx_free][:, idx_free].tocsc()
    L_fx = L[idx_free][:, idx_fix]
    V2 = V.copy()
    rhs = -(L_fx @ V[idx_fix])
    sol = spsolve(L_ff, rhs)
    V2[idx_free] = np.asarray(sol).reshape(-1, 3)
    return V2, free


def flip_edges(V: np.ndarray, F: np.ndarray, max_dihedral_deg: float = 10.0,
               passes: int = 6) -> np.ndarray:
    """Delaunay-style edge flips where the surface is nearly flat: an edge whose two
    opposite angles sum to more than 180 deg is replaced by the other diagonal, when the
    two faces are within `max_dihedral_deg` of coplanar (so the shape does not change),
    neither new face folds over, and the new edge does not exist yet. Keeps the vertex
    set and closedness; returns F.
    """
    F = F.copy()
    n = len(V)
    cos_max = np.cos(np.radians(max_dihedral_deg))
    for _ in range(passes):
        m = len(F)
        he = half_edges(F, order="corner")
        corner = np.repeat(np.arange(3), m)  # half-edge k = F[f, i] -> F[f, i+1]
        face = np.tile(np.arange(m), 3)
        key = he[:, 0] * n + he[:, 1]
        order = np.argsort(key)
        rkey = he[:, 1] * n + he[:, 0]
        pos = np.minimum(np.searchsorted(key[order], rkey), len(key) - 1)
        twin = np.where(key[order][pos] == rkey, order[pos], -1)
        h = np.flatnonzero((twin >= 0) & (he[:, 0] < he[:, 1]))
        g = twin[h]
        a, b = he[h, 0], he[h, 1]
        c = F[face[h], (corner[h] + 2) % 3]
        d = F[face[g], (corner[g] + 2) % 3]
        pa, pb, pc, pd = V[a], V[b], V[c], V[d]
        n1 = np.cross(pb - pa, pc - pa)
        n2 = np.cross(pa - pb, pd - pb)
        l1, l2 = np.linalg.norm(n1, axis=1), np.linalg.norm(n2, axis=1)
        flat = np.einsum("ij,ij->i", n1, n2) >= cos_max * l1 * l2
        bad = corner_angles(pc, pa, pb) + corner_angles(pd, pb, pa) > np.pi + 1e-9
        m1 = np.cross(pd - pa, pc - pa)
        m2 = np.cross(pb - pd, pc - pd)
        no_fold = (np.einsum("ij,ij->i", m1, n1) > 0) & (np.einsum("ij,ij->i", m2, n1) > 0)
        cand = np.flatnonzero(flat & bad & no_fold & (c != d) & (l1 > 1e-20) & (l2 > 1e-20))
        if len(cand) == 0:
            break
        edge_set = set(np.minimum(key, rkey).tolist())
        valence = np.bincount(he[:, 0], minlength=n)
        touched = np.zeros(m, dtype=bool)
        flips = 0
        for i in cand.tolist():  # greedy, faces at most once per pass
            f1, f2 = face[h[i]], face[g[i]]
            ai, bi, ci, di = int(a[i]), int(b[i]), int(c[i]), int(d[i])
            new_edge = min(ci, di) * n + max(ci, di)
            if touched[f1] or touched[f2] or new_edge in edge_set:
                continue
            if valence[ai] <= 3 or valence[bi] <= 3:
                continue  # a valence-2 vertex would make two faces back to back
            valence[ai] -= 1
            valence[bi] -= 1
            valence[ci] += 1
            valence[di] += 1
            F[f1] = (a[i], di, ci)
            F[f2] = (di, b[i], ci)
            touched[f1] = touched[f2] = True
            edge_set.add(new_edge)
            flips += 1
        if flips == 0:
            break
    return F


# Two edge flips, kept apart on purpose. `flip_edges` (the mesh stage, after decimation)
# and `delaunay_flip_pass` (the dataset's marching-cubes relaxation) share the idea but
# not one rule:
#                     flip_edges                        delaunay_flip_pass
#   opposite angles   > pi + 1e-9                       > pi + 1e-6
#   flatness          unnormalized normals, 10 deg      unit normals, 35 deg
#   fold test         against the first face's normal   against the two faces' mean
#   valence           refused at <= 3, running count    refused at <= 4, pass-start count
#   order             half-edge order                   most obtuse first
#   twins             looked up (open meshes allowed)   paired (closed manifold only)
#   passes            until none (at most `passes`)     one
#   new faces         (a, d, c), (d, b, c)              (c, a, d), (d, b, c)
# One function would need a switch per row; the mesh stage's output and the dataset are
# byte-fixed by these exact rules (cache keys, ground truth), so each keeps its own.


def delaunay_flip_pass(V: np.ndarray, F: np.ndarray, max_dihedral_deg: float = 35.0
                       ) -> tuple[np.ndarray, int]:
    """One pass of Delaunay edge flips on a closed, oriented, manifold mesh (the
    dataset's relaxation, `pipeline.objects.implicit.relax`).

    An interior edge ab with opposite corners c (face abc) and d (face bad) is flipped to
    cd when the opposite angles sum to more than pi, the two faces' unit normals are
    within `max_dihedral_deg` (creases sharper than that keep their edges), the new faces
    keep the orientation, a and b keep valence >= 4, and cd is not an edge yet. The most
    obtuse candidates go first; flips sharing a face are not done in the same pass.

    V : (n, 3) float64, F : (m, 3) int64
    returns (new faces (m, 3) int64, number of flips)
    """
    n = len(V)
    f = F.copy()
    he = half_edges(f)  # face order: half-edge h is in face h // 3, from its corner h % 3
    key = np.minimum(he[:, 0], he[:, 1]) * n + np.maximum(he[:, 0], he[:, 1])
    order = np.argsort(key, kind="stable")
    h1, h2 = order[0::2], order[1::2]
    f1, k1 = h1 // 3, h1 % 3
    f2, k2 = h2 // 3, h2 % 3
    a, b = f[f1, k1], f[f1, (k1 + 1) % 3]
    c = f[f1, (k1 + 2) % 3]
    d = f[f2, (k2 + 2) % 3]
    pa, pb, pc, pd = V[a], V[b], V[c], V[d]
    opp = corner_angles(pc, pa, pb) + corner_angles(pd, pb, pa)
    cand = opp > np.pi + 1e-6
    n1 = face_normals(V, f[f1])
    n2 = face_normals(V, f[f2])
    u1 = n1 / (np.linalg.norm(n1, axis=1, keepdims=True) + 1e-300)
    u2 = n2 / (np.linalg.norm(n2, axis=1, keepdims=True) + 1e-300)
    cand &= np.einsum("ij,ij->i", u1, u2) > np.cos(np.radians(max_dihedral_deg))
    avg = u1 + u2
    m1 = np.cross(pa - pc, pd - pc)  # new face (c, a, d)
    m2 = np.cross(pb - pd, pc - pd)  # new face (d, b, c)
    cand &= (np.einsum("ij,ij->i", m1, avg) > 0) & (np.einsum("ij,ij->i", m2, avg) > 0)
    valence = np.bincount(f.ravel(), minlength=n)
    cand &= (valence[a] > 4) & (valence[b] > 4)
    existing = set(key[h1].tolist())
    idx = np.flatnonzero(cand)
    idx = idx[np.argsort(-opp[idx], kind="stable")]
    used = np.zeros(len(f), dtype=bool)
    done = 0
    for i in idx.tolist():
        fa, fb = f1[i], f2[i]
        if used[fa] or used[fb]:
            continue
        ci, di = int(c[i]), int(d[i])
        new_key = min(ci, di) * n + max(ci, di)
        if new_key in existing:
            continue
        existing.add(new_key)
        ai, bi = int(a[i]), int(b[i])
        f[fa] = (ci, ai, di)
        f[fb] = (di, bi, ci)
        used[fa] = used[fb] = True
        done += 1
    return f, done


def relax_vertices(V: np.ndarray, F: np.ndarray, reference: "Mesh", iterations: int = 5,
                   step: float = 0.5, fixed: np.ndarray | None = None) -> np.ndarray:
    """Tangential relaxation: each vertex moves `step` of the way to the mean of its
    neighbours within its tangent plane, then back onto the `reference` surface (the
    dense mesh before decimation). Evens out triangle shapes without changing the
    connectivity or leaving the surface. Returns V.
    """
    import open3d as o3d

    scene = raycasting_scene(reference.vertices, reference.faces)
    A = vertex_adjacency(len(V), F)
    deg = np.asarray(A.sum(axis=1)).ravel()
    V = V.copy()
    for _ in range(iterations):
        nrm = vertex_normals(V, F)
        delta = (A @ V) / deg[:, None] - V
        delta -= np.einsum("ij,ij->i", delta, nrm)[:, None] * nrm
        moved = V + step * delta
        if fixed is not None:
            moved[fixed] = V[fixed]
        ans = scene.compute_closest_points(o3d.core.Tensor(moved.astype(np.float32)))
        proj = ans["points"].numpy().astype(np.float64)
        if fixed is not None:
            proj[fixed] = V[fixed]
        V = proj
    return V
