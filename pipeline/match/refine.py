"""From a functional map to point-to-point maps, and the two refinements.

- `fmap_to_p2p`: both directions by nearest neighbour in one spectral embedding
  (rows of Phi_1 C_12^T against rows of Phi_2), with KD-trees. The embedding is a 2-D
  manifold in R^k, so scipy's cKDTree stays fast even at k = 100 (~10 ms for 3000 points).
- `zoomout` (Melzi et al. 2019): alternate p2p <-> C while growing the basis one step at
  a time; run on farthest-point subsamples, then a few rounds at full resolution
  (`zoomout_rounds`).
- `orientation_projection`: the functional map nearest to a given one that commutes with
  the orientation operators (Ren et al. 2018's term, applied after ZoomOut).
- `bcicp` (Ren et al. 2018, after the authors' `bcicp_refine.m` / `refine_pMap.m`):
  maps in both directions refined jointly for bijectivity (a joint embedding with C_12 and
  C_21, then the "bijective ICP" step with the orthogonalized round-trip maps), coverage
  (re-targeting vertices whose image has several preimages onto uncovered vertices) and
  continuity (detect edges whose images tear apart; re-map small torn-off islands from
  the surrounding correct region, and smooth torn vertices by their neighbours'
  displacement). Differences from the MATLAB code, for speed at 3000 vertices: nearest
  vertices and distances inside a mesh are Euclidean (the code uses a full geodesic
  matrix; both are local queries where the two agree), "continuous" means the images of
  an edge's ends are within two rings of each other (the code compares the mapped edge's
  geodesic length with the longest edge), and the candidate set of the smoothing step is
  the 2-ring of the neighbours' images without the code's connected-component pruning.
  The coupling step composes each map with the orthogonal projection of its round trip
  (C12 <- C12 orth(C21 C12)); the code takes C12 <- C21^T orth(C21 C12). On synthetic
  pairs the two gave errors equal to within 3 % (0.0132 vs 0.0134, 0.0020 vs 0.0020);
  ours keeps C12's own estimate.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from pipeline.match.laplacian import SpectralBasis

log = logging.getLogger(__name__)

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 2


# --------------------------------------------------------------------------- conversions


#: Above this dimension nearest neighbours are found by blocked brute force (float32
#: GEMM) instead of a KD-tree: measured at n = 3000, k = 100, cKDTree took 0.28 s per
#: direction on a real map's embedding, the GEMM 0.1 s for both directions at once.
KDTREE_MAX_DIM = 8
#: Query rows per distance block: 256 x 3000 float32 (3 MB) stays in cache for the
#: additions and the argmin that follow the GEMM; blocks of 1024 (12 MB) did not, and a
#: search of 3000 x 3000 at k = 100 took ~30 % longer (38 against 29 ms; both ways 57
#: against 37 ms). The GEMM's rows do not depend on the blocking: the same maps.
_BLOCK = 256


def _distance_blocks(points: np.ndarray, queries: np.ndarray, *, full: bool, sq_points=None, sq_queries=None):
    """Yield (j0, j1, d): d (j1 - j0, len(points)) float32 squared distances of query rows
    j0:j1 to every point, |q|^2 - 2 q.p + |p|^2 by a blocked float32 GEMM. Without `full`
    |q|^2 is left out: it is constant per row and does not change a row's argmin.
    sq_points (len(points),), sq_queries (len(queries),): the squared norms, when the
    rows are only a factorization of the inner products (`nearest_both_gram`)."""
    a = np.ascontiguousarray(points, dtype=np.float32)
    b = np.ascontiguousarray(queries, dtype=np.float32)
    na = np.einsum("ij,ij->i", a, a) if sq_points is None else np.asarray(sq_points, dtype=np.float32)
    nb = None
    if full:
        nb = np.einsum("ij,ij->i", b, b) if sq_queries is None else np.asarray(sq_queries, dtype=np.float32)
    # -2 q.p as (-2 q).p: scaling by a power of two is exact, so the product is the same
    # to the bit, without a pass over every block
    b_2 = b * np.float32(-2.0)
    for j0 in range(0, len(b), _BLOCK):
        j1 = min(j0 + _BLOCK, len(b))
        d = b_2[j0:j1] @ a.T
        d += na[None, :]
        if full:
            d += nb[j0:j1, None]
        yield j0, j1, d


def nearest(points: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """(len(queries),) int64 index of the nearest row of `points` for each query row."""
    if points.shape[1] <= KDTREE_MAX_DIM:
        _, idx = cKDTree(points).query(queries, k=1, workers=1)
        return idx.astype(np.int64)
    out = np.empty(len(queries), dtype=np.int64)
    for j0, j1, d in _distance_blocks(points, queries, full=False):
        out[j0:j1] = d.argmin(axis=1)
    return out


def nearest_both(emb_1: np.ndarray, emb_2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-neighbour maps both ways between two point sets in one embedding.

    emb_1 : (n1, d), emb_2 : (n2, d). Returns (nn_12 (n1,) into emb_2, nn_21 (n2,) into emb_1),
    by KD-trees for d <= KDTREE_MAX_DIM, above that both from one blocked float32 distance
    computation (faster than a KD-tree in the spectral dimensions): row minima give nn_21,
    running column minima across the blocks nn_12.
    """
    if emb_1.shape[1] <= KDTREE_MAX_DIM:
        return (
            cKDTree(emb_2).query(emb_1, k=1, workers=1)[1].astype(np.int64),
            cKDTree(emb_1).query(emb_2, k=1, workers=1)[1].astype(np.int64),
        )
    return _nearest_both_blocks(emb_1, emb_2)


def nearest_both_gram(emb_1: np.ndarray, emb_2: np.ndarray, sq_1: np.ndarray, sq_2: np.ndarray):
    """`nearest_both` between point sets y1 (n1, D), y2 (n2, D) given only through their
    inner products y1 y2^T = emb_1 emb_2^T (emb_1 (n1, d), emb_2 (n2, d), d < D) and
    squared norms sq_1 (n1,), sq_2 (n2,): the GEMM runs in d dimensions instead of D."""
    return _nearest_both_blocks(emb_1, emb_2, sq_1, sq_2)


def _nearest_both_blocks(emb_1, emb_2, sq_1=None, sq_2=None):
    n1 = len(emb_1)
    nn_21 = np.empty(len(emb_2), dtype=np.int64)
    nn_12 = np.zeros(n1, dtype=np.int64)
    best_12 = np.full(n1, np.inf, dtype=np.float32)
    for j0, j1, d in _distance_blocks(emb_1, emb_2, full=True, sq_points=sq_1, sq_queries=sq_2):
        nn_21[j0:j1] = d.argmin(axis=1)
        rows = d.argmin(axis=0)
        col_min = d[rows, np.arange(n1)]
        better = col_min < best_12
        best_12[better] = col_min[better]
        nn_12[better] = rows[better] + j0
    return nn_12, nn_21


def fmap_to_p2p(C_12: np.ndarray, evecs_1: np.ndarray, evecs_2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(p2p_12 (n1,), p2p_21 (n2,)) int64 from C_12 (k2, k1).

    Vertex i of shape 1 and vertex j of shape 2 correspond when the delta at i, pushed
    through C_12, looks like the delta at j: rows Phi_1[i] C_12^T and Phi_2[j] are close.
    Both directions are nearest neighbours in that one embedding (two one-way searches:
    close to inverse of each other on a good map, not guaranteed to be).
    """
    k2, k1 = C_12.shape
    emb_1 = evecs_1[:, :k1] @ C_12.T
    return nearest_both(emb_1, evecs_2[:, :k2])


def p2p_to_fmap(p2p_21: np.ndarray, evecs_1: np.ndarray, evecs_2: np.ndarray, mass_2: np.ndarray) -> np.ndarray:
    """C_12 (k2, k1) of the pull-back by p2p_21 (n2,): Phi_2^T M_2 Phi_1[p2p_21]."""
    return evecs_2.T @ (mass_2[:, None] * evecs_1[p2p_21])


def farthest_points(vertices: np.ndarray, n: int) -> np.ndarray:
    """(min(n, len),) int64 farthest-point sample of the vertices, deterministic.

    Open3D's C++ farthest-point down-sampling (it starts from vertex 0), mapped back to
    vertex indices.
    """
    import open3d as o3d

    n = min(int(n), len(vertices))
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.array(vertices, dtype=np.float64)))
    sample = np.asarray(pc.farthest_point_down_sample(n).points)
    return cKDTree(vertices).query(sample, k=1)[1].astype(np.int64)


# --------------------------------------------------------------------------- ZoomOut


def zoomout(
    C_12: np.ndarray,
    basis_1: SpectralBasis,
    basis_2: SpectralBasis,
    k_final: int,
    *,
    step: int = 1,
    sample_1: np.ndarray | None = None,
    sample_2: np.ndarray | None = None,
) -> np.ndarray:
    """ZoomOut from C_12 (k2, k1) up to (k_final, k_final); returns the refined C_12.

    sample_1, sample_2: vertex subsets to iterate on (e.g. `farthest_points`); None = all.
    On a subsample the spectral coefficients come from a least-squares fit (the lumped
    mass is no longer an exact inner product there), from one Gram matrix computed once.
    `zoomout_rounds` continues at full resolution.
    """
    k2, k1 = C_12.shape
    sub1 = slice(None) if sample_1 is None else sample_1
    sub2 = slice(None) if sample_2 is None else sample_2
    phi_1 = np.ascontiguousarray(basis_1.evecs[sub1, :k_final])
    phi_2 = np.ascontiguousarray(basis_2.evecs[sub2, :k_final])
    if sample_2 is None:
        w2 = basis_2.mass
        gram = None
    else:
        w2 = None
        gram = phi_2.T @ phi_2
    C = C_12
    while k1 < k_final or k2 < k_final:
        p2p_21 = nearest(phi_1[:, :k1] @ C.T, phi_2[:, :k2])
        k1, k2 = min(k1 + step, k_final), min(k2 + step, k_final)
        pulled = phi_1[p2p_21, :k1]
        if gram is None:
            C = phi_2[:, :k2].T @ (w2[:, None] * pulled)
        else:
            C = np.linalg.solve(gram[:k2, :k2], phi_2[:, :k2].T @ pulled)
    return C


def zoomout_rounds(C_12: np.ndarray, basis_1: SpectralBasis, basis_2: SpectralBasis, n_rounds: int) -> np.ndarray:
    """`n_rounds` ZoomOut rounds at C_12's size (k2, k1) on all vertices: p2p_21 by
    nearest neighbour, then C_12 = Phi_2^T M_2 Phi_1[p2p_21]."""
    k2, k1 = C_12.shape
    evecs_1 = np.ascontiguousarray(basis_1.evecs[:, :k1])
    evecs_2 = np.ascontiguousarray(basis_2.evecs[:, :k2])
    for _ in range(n_rounds):
        C_12 = p2p_to_fmap(nearest(evecs_1 @ C_12.T, evecs_2), evecs_1, evecs_2, basis_2.mass)
    return C_12


def orientation_projection(
    C_12: np.ndarray, O_1: np.ndarray, O_2: np.ndarray, weight: float, *, n_iter: int = 10
) -> np.ndarray:
    """C_12 (k2, k1) pulled towards commuting with the orientation operators
    O_1 (q, k1, k1), O_2 (q, k2, k2) (`fmap.orientation_operators`):

        argmin_C ||C - C_12||^2 + lam * sum_d ||C O_1d - O_2d C||^2,
        lam = weight * k1 / sum_d (||O_1d||^2 + ||O_2d||^2)

    (the data term is ~k1 for a near-orthonormal map, so `weight` compares the two terms
    on a common scale).

    Why: ZoomOut's nearest-neighbour rounds know nothing about orientation. Where a
    deformation makes a local mirror image the more isometric match (the inner side of a
    bent cable, compressed in both poses, matched to itself although the bends turn
    opposite ways; a limb's twist), ZoomOut settles on it once the basis resolves it
    (above ~50 eigenfunctions), long after the fit's orientation term has had its say.
    Pulling the final map back towards orientation preservation and re-snapping it with
    full-resolution rounds (`zoomout_rounds`) moves it out of that basin: on the dataset
    benchmark it cuts the cable's error by a third and the teddy's by an eighth.

    Solved by conjugate gradients on the normal equations, preconditioned by the
    Sylvester part (the terms C B_1 + A_2 C with B_1 = sum O_1 O_1^T, A_2 = sum O_2^T O_2,
    inverted in their eigenbases); `n_iter` iterations, deterministic. Each iteration
    costs four batched (q, k, k) products. Ten iterations leave a relative residual of
    ~0.4 at k = 100; thirty (residual 0.04) gave the same benchmark errors, so this is
    used as a fixed-budget smoother, not solved to convergence.
    """
    k2, k1 = C_12.shape
    scale = float(np.square(O_1).sum() + np.square(O_2).sum())
    if weight <= 0 or scale <= 0:
        return C_12
    lam = weight * k1 / scale
    B_1 = np.einsum("dij,dkj->ik", O_1, O_1)
    A_2 = np.einsum("dji,djk->ik", O_2, O_2)
    b, V_1 = np.linalg.eigh(B_1)
    a, V_2 = np.linalg.eigh(A_2)
    denom = 1.0 + lam * (a[:, None] + b[None, :])
    O_1T, O_2T = O_1.transpose(0, 2, 1), O_2.transpose(0, 2, 1)

    def normal(C):
        # (I + lam H) vec(C), H the Hessian of the commutator term
        cross = np.matmul(np.matmul(O_2, C), O_1T).sum(0) + np.matmul(np.matmul(O_2T, C), O_1).sum(0)
        return C + lam * (C @ B_1 + A_2 @ C - cross)

    def precondition(R):
        return V_2 @ ((V_2.T @ R @ V_1) / denom) @ V_1.T

    X = precondition(C_12)
    R = C_12 - normal(X)
    Z = precondition(R)
    P = Z
    rz = float((R * Z).sum())
    for _ in range(n_iter):
        AP = normal(P)
        step = rz / float((P * AP).sum())
        X = X + step * P
        R = R - step * AP
        Z = precondition(R)
        rz_new = float((R * Z).sum())
        P = Z + (rz_new / rz) * P
        rz = rz_new
    log.debug("orientation projection: relative residual %.2e", np.linalg.norm(R) / np.linalg.norm(C_12))
    return X


# --------------------------------------------------------------------------- BCICP


#: Largest mesh whose 2-ring adjacency `_Surface` also keeps as a dense bit matrix
#: (n^2 / 8 bytes: 1.1 MB at 3000 vertices, 8 MB at this size), for `_Surface.in_ring2`:
#: BCICP asks "is b within two rings of a" ~10^5 times a step, and a bit lookup in a
#: table that stays in cache is several times cheaper than a binary search of the sorted
#: keys (the larger meshes' path).
RING2_BITS_MAX = 8192


class _Surface:
    """What BCICP needs of one mesh: positions, 1-ring and 2-ring adjacency, a KD-tree."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        n = len(vertices)
        self.n = n
        self.x = vertices
        e = mesh_edges(n, faces)
        self.edges = e
        # = geometry.vertex_adjacency(n, faces), from the edges already at hand
        half = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
        self.adj = (half + half.T).tocsr()
        eye = sp.identity(n, format="csr")
        ring1 = self.adj + eye
        self.ring2 = (ring1 @ ring1).tocsr()
        self.ring2.data[:] = 1.0
        self.ring2.sort_indices()
        self.ring2_keys = _keys(self.ring2)
        self.ring2_bits = None
        if n <= RING2_BITS_MAX:  # (n, ceil(n / 8)) uint8, bit (7 - b % 8) of byte b // 8
            rows, cols = np.divmod(self.ring2_keys, n)
            self.ring2_bits = np.zeros((n, (n + 7) // 8), dtype=np.uint8)
            np.bitwise_or.at(self.ring2_bits, (rows, cols >> 3), np.uint8(0x80) >> (cols & 7).astype(np.uint8))
        self.degree = np.asarray(self.adj.sum(1)).ravel()
        self.tree = cKDTree(vertices)
        self.max_edge = float(np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1).max())

    def in_ring2(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(broadcast shape) bool: vertex b lies within two rings of vertex a (int arrays
        that broadcast together); = _within(self.ring2, a, b)."""
        if self.ring2_bits is None:
            a, b = np.broadcast_arrays(a, b)
            return _within(self.ring2, a.ravel(), b.ravel(), self.ring2_keys).reshape(a.shape)
        return (self.ring2_bits[a, b >> 3] & (np.uint8(0x80) >> (b & 7).astype(np.uint8))) != 0


def mesh_edges(n: int, faces: np.ndarray) -> np.ndarray:
    """(e, 2) int64 undirected edges, sorted per row and lexicographically: the same array
    as `geometry.unique_edges(faces)[0]`, by one int64 code a * n + b per edge (an
    integer sort is ~10x faster than np.unique(axis=0) on rows)."""
    f = np.asarray(faces, dtype=np.int64)
    a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    codes = np.unique(np.minimum(a, b) * n + np.maximum(a, b))
    return np.stack([codes // n, codes % n], axis=1)


def _keys(ring: sp.csr_matrix) -> np.ndarray:
    """Sorted int64 keys row * ncols + col of the stored entries of a CSR matrix with
    sorted indices (what `_within` searches)."""
    rows = np.repeat(np.arange(ring.shape[0], dtype=np.int64), np.diff(ring.indptr))
    return rows * np.int64(ring.shape[1]) + ring.indices


def _within(ring: sp.csr_matrix, a: np.ndarray, b: np.ndarray, flat: np.ndarray | None = None) -> np.ndarray:
    """(len(a),) bool: ring[a[i], b[i]] is stored, for a CSR matrix with sorted indices.

    Vectorized membership test: stored entries as sorted flat keys row * ncols + col
    (`flat`: `_keys(ring)` when the caller has it cached).
    """
    ncols = np.int64(ring.shape[1])
    if flat is None:
        flat = _keys(ring)
    keys = a.astype(np.int64) * ncols + b
    pos = np.minimum(np.searchsorted(flat, keys), len(flat) - 1)
    return flat[pos] == keys


def _torn_vertices(T: np.ndarray, src: _Surface, dst: _Surface) -> np.ndarray:
    """(n_src,) bool: vertices of `src` on an edge whose images under T are not within 2 rings."""
    a, b = src.edges[:, 0], src.edges[:, 1]
    torn = ~dst.in_ring2(T[a], T[b])
    bad = np.zeros(src.n, dtype=bool)
    bad[a[torn]] = True
    bad[b[torn]] = True
    return bad


def _fix_outliers(T: np.ndarray, src: _Surface, dst: _Surface, max_fraction: float = 0.08) -> np.ndarray:
    """fix_pMap_outliers: islands (< 8 % of the vertices) cut off by torn edges take the
    image of an adjacent vertex of the main region, one ring per call (as in the code)."""
    bad = _torn_vertices(T, src, dst)
    if not bad.any():
        return T
    keep = ~bad
    a, b = src.edges[:, 0], src.edges[:, 1]
    sel = keep[a] & keep[b]
    g = sp.coo_matrix((np.ones(sel.sum()), (a[sel], b[sel])), shape=(src.n, src.n))
    _, comp = connected_components(g, directed=False)
    sizes = np.bincount(comp)
    main = int(np.argmax(sizes))
    wrong = (comp != main) & (sizes[comp] < max_fraction * src.n)
    wrong |= bad
    good = comp == main
    good &= ~bad
    # For each wrong vertex adjacent to a good one: copy the image of its first (lowest
    # numbered) good neighbour. On the CSR rows directly: sparse fancy indexing
    # (adj[wrong][:, good].argmax) gave the same vertex at several times the cost.
    rows, nbrs = _rows_of(src.adj, np.flatnonzero(wrong))
    nbrs = np.where(good[nbrs], nbrs, src.n)
    first_good = _segment_min(nbrs, rows, int(wrong.sum()), src.n)
    has = first_good < src.n
    if not has.any():
        return T
    T = T.copy()
    T[np.flatnonzero(wrong)[has]] = T[first_good[has]]
    return T


def _rows_of(csr: sp.csr_matrix, ind: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(r, cols): the stored entries of rows ind (len(ind),) of a CSR matrix, in storage
    order; r[e] is the position in ind of entry e's row, cols[e] its column."""
    starts, counts = csr.indptr[ind], np.diff(csr.indptr)[ind]
    r = np.repeat(np.arange(len(ind)), counts)
    offsets = np.cumsum(counts) - counts
    pos = np.arange(int(counts.sum())) - np.repeat(offsets - starts, counts)
    return r, csr.indices[pos].astype(np.int64)


def _segment_min(values: np.ndarray, rows: np.ndarray, n_rows: int, empty: int) -> np.ndarray:
    """(n_rows,) minimum of values per row (rows sorted ascending), `empty` for none."""
    out = np.full(n_rows, empty, dtype=np.int64)
    np.minimum.at(out, rows, values)
    return out


def _smooth_torn(T: np.ndarray, src: _Surface, dst: _Surface, everywhere: bool = False) -> np.ndarray:
    """get_smoothed_pMap / smooth_complete_pMap: a torn vertex (every vertex if
    `everywhere`) moves to the vertex nearest to its position plus its 1-ring's mean
    displacement, among the 2-ring of its neighbours' images."""
    coverage = _n_covered(T, dst.n) / len(T)
    if coverage < 0.6 and not everywhere:
        return T
    ind = np.arange(src.n) if everywhere else np.flatnonzero(_torn_vertices(T, src, dst))
    if len(ind) == 0:
        return T
    disp = dst.x[T] - src.x  # (n_src, 3)
    nb = src.adj[ind]
    mean_disp = (nb @ disp) / np.maximum(np.asarray(nb.sum(1)), 1)
    target_pos = src.x[ind] + mean_disp
    k = min(16, dst.n)
    _, cand = dst.tree.query(target_pos, k=k, workers=1)  # (len, k) nearest first
    ok = _allowed(T, nb, cand, src, dst)
    has = ok.any(axis=1)
    first = ok.argmax(axis=1)
    T = T.copy()
    T[ind[has]] = cand[has, first[has]]
    return T


def _allowed(T: np.ndarray, nb: sp.csr_matrix, cand: np.ndarray, src: _Surface, dst: _Surface) -> np.ndarray:
    """(m, k) bool: candidate cand[r, c] (a vertex of dst) lies within 2 rings of the
    image T[j] of some neighbour j of row r, nb (m, n_src) the rows of src's adjacency
    in question: the nonzeros of nb @ P_T @ ring2 (P_T the map as a 0/1 matrix) at the
    candidates. By that sparse product where dst has no bit table, else by one bit
    lookup per (neighbour, candidate) pair, or-ed over each row's neighbours: the same
    set (the product's entries are sums of positive terms)."""
    m, k = cand.shape
    if dst.ring2_bits is None:
        P = sp.csr_matrix((np.ones(src.n), (np.arange(src.n), T)), shape=(src.n, dst.n))
        allowed_mat = (nb @ P @ dst.ring2).tocsr()
        allowed_mat.sort_indices()
        return _within(allowed_mat, np.repeat(np.arange(m), k), cand.ravel()).reshape(m, k)
    counts = np.diff(nb.indptr)
    rows = np.repeat(np.arange(m), counts)
    hit = dst.in_ring2(T[nb.indices][:, None], cand[rows])  # (entries, k)
    out = np.zeros((m, k), dtype=bool)
    has = counts > 0
    if has.any():
        out[has] = np.logical_or.reduceat(hit, nb.indptr[:-1][has], axis=0)
    return out


def _preimage_count(T: np.ndarray, n_dst: int) -> np.ndarray:
    return np.bincount(T, minlength=n_dst)


def _cover_many_to_one(T21: np.ndarray, s2: _Surface, s1: _Surface, limit: int = 4) -> np.ndarray:
    """pMapCoverage_smooth_many2one: preimages of an over-hit vertex w (> 4) are spread
    out by their own offsets around w."""
    freq = _preimage_count(T21, s1.n)
    over = freq > limit
    src = np.flatnonzero(over[T21])
    if len(src) == 0:
        return T21
    w = T21[src]
    sums = np.zeros((s1.n, 3))
    np.add.at(sums, w, s2.x[src])
    mean_pre = sums[w] / freq[w][:, None]
    T21 = T21.copy()
    T21[src] = s1.tree.query(s2.x[src] + (s1.x[w] - mean_pre), k=1, workers=1)[1]
    return T21


def _cover_from_inverse(T21: np.ndarray, s2: _Surface, s1: _Surface, T12: np.ndarray) -> np.ndarray:
    """pMapCoverage_uncoveredVtxHaveMultiPreImages_from_invMap: an uncovered vertex v of
    shape 1 takes s = T12[v] as preimage when T21[s] has other preimages anyway."""
    freq = _preimage_count(T21, s1.n)
    v = np.flatnonzero(freq == 0)
    s = T12[v]
    ok = freq[T21[s]] > 1
    T21 = T21.copy()
    T21[s[ok]] = v[ok]
    return T21


def _cover_nearest_multi(T21: np.ndarray, s2: _Surface, s1: _Surface, T12: np.ndarray) -> np.ndarray:
    """pMapCoverage_NNwithMultiPreImg_to_uncoveredVtx: for an uncovered v, the vertex w
    near T12[v] whose image has several preimages is re-targeted to v unless that is
    clearly worse (2 %) for the round trip."""
    freq = _preimage_count(T21, s1.n)
    v = np.flatnonzero(freq == 0)
    search = np.flatnonzero(freq[T21] > 1)
    if len(v) == 0 or len(search) == 0:
        return T21
    _, j = cKDTree(s2.x[search]).query(s2.x[T12[v]], k=1, workers=1)
    w = search[j]
    err_old = np.linalg.norm(s2.x[T12[T21[w]]] - s2.x[w], axis=1)
    err_new = np.linalg.norm(s2.x[T12[v]] - s2.x[w], axis=1)
    ok = (err_old - err_new) > -2e-2 * err_old
    T21 = T21.copy()
    T21[w[ok]] = v[ok]
    return T21


def _cover_best_pair(T21: np.ndarray, s2: _Surface, s1: _Surface, T12: np.ndarray) -> np.ndarray:
    """pMapCoverage6: pair each uncovered v with the nearest multi-preimage vertex w of
    shape 2 and re-target w to v when the round trip improves; one v per w (the best)."""
    freq = _preimage_count(T21, s1.n)
    v = np.flatnonzero(freq == 0)
    src = np.flatnonzero(freq[T21] > 1)
    if len(v) == 0 or len(src) == 0:
        return T21
    _, j = cKDTree(s2.x[src]).query(s2.x[T12[v]], k=1, workers=1)
    w = src[j]
    err_new = np.linalg.norm(s2.x[T12[v]] - s2.x[w], axis=1)
    err_old = np.linalg.norm(s2.x[T12[T21[w]]] - s2.x[w], axis=1)
    ok = err_new < err_old
    w, v, err_new = w[ok], v[ok], err_new[ok]
    if len(w) == 0:
        return T21
    order = np.lexsort((err_new, w))  # best first within each w
    w, v = w[order], v[order]
    first = np.r_[True, w[1:] != w[:-1]]
    T21 = T21.copy()
    T21[w[first]] = v[first]
    return T21


def _n_covered(T: np.ndarray, n_dst: int) -> int:
    """Distinct values of T (n,) in [0, n_dst): len(np.unique(T)) without the sort."""
    return int(np.count_nonzero(np.bincount(T, minlength=n_dst)))


def _coverage(T: np.ndarray, n_dst: int) -> float:
    return _n_covered(T, n_dst) / n_dst


def refine_pmaps(T21, T12, s1: _Surface, s2: _Surface, n_iter: int = 2):
    """refine_pMap: coverage + outlier removal + smoothness, alternating both directions."""
    T12 = _cover_many_to_one(T12, s1, s2)
    T21 = _cover_many_to_one(T21, s2, s1)
    T21 = _cover_from_inverse(T21, s2, s1, T12)
    T12 = _cover_from_inverse(T12, s1, s2, T21)
    T12 = _smooth_torn(T12, s1, s2)
    T21 = _smooth_torn(T21, s2, s1)
    for _ in range(n_iter):
        for step in (_cover_nearest_multi, _cover_best_pair):
            prev = -1.0
            for _inner in range(5):  # the code loops until coverage stops growing
                cov = _coverage(T12, s2.n)
                if cov - prev <= 1e-4 * max(prev, 1e-4):
                    break
                prev = cov
                T21 = step(T21, s2, s1, T12)
                T12 = step(T12, s1, s2, T21)
                T21 = _cover_from_inverse(T21, s2, s1, T12)
                T12 = _cover_from_inverse(T12, s1, s2, T21)
            T12 = _smooth_torn(T12, s1, s2)
            T21 = _smooth_torn(T21, s2, s1)
        if _coverage(T21, s1.n) > 0.5 and _coverage(T12, s2.n) > 0.5:
            T21 = _fix_outliers(T21, s2, s1)
            T12 = _fix_outliers(T12, s1, s2)
    return T21, T12


def _orthogonal(W: np.ndarray) -> np.ndarray:
    """mat_projection: the nearest (semi-)orthogonal matrix, U V^T of the SVD."""
    u, _, vt = np.linalg.svd(W, full_matrices=False)
    return u @ vt


def bcicp(
    basis_1: SpectralBasis,
    basis_2: SpectralBasis,
    vertices_1: np.ndarray,
    faces_1: np.ndarray,
    vertices_2: np.ndarray,
    faces_2: np.ndarray,
    p2p_12: np.ndarray,
    p2p_21: np.ndarray,
    *,
    k: int = 50,
    n_iter: int = 5,
    n_refine: int = 2,
    smooth_all: bool = True,
    n_smooth: int = 3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """BCICP refinement of initial maps; returns (C_12 (k, k), p2p_12 (n1,), p2p_21 (n2,)).

    vertices_* : (n, 3) in a common frame and scale (e.g. both unit-area and centred):
    the coverage and smoothing steps use 3-D displacements between the shapes.
    n_smooth   : the opening ICP rounds in the functional space (the authors' 3; fewer
                 cost less after ZoomOut, `fm`'s `bcicp_smooth` says what they change)
    """
    s1, s2 = _Surface(vertices_1, faces_1), _Surface(vertices_2, faces_2)
    phi_1 = np.ascontiguousarray(basis_1.evecs[:, :k])
    phi_2 = np.ascontiguousarray(basis_2.evecs[:, :k])
    m1, m2 = basis_1.mass, basis_2.mass
    T12, T21 = p2p_12.copy(), p2p_21.copy()

    # "smooth the map in functional space": a few plain ICP steps in each direction
    for _ in range(n_smooth):
        C12 = p2p_to_fmap(T21, phi_1, phi_2, m2)
        C21 = p2p_to_fmap(T12, phi_2, phi_1, m1)
        T12 = nearest(phi_2 @ C21.T, phi_1)
        T21 = nearest(phi_1 @ C12.T, phi_2)
    T21, T12 = refine_pmaps(T21, T12, s1, s2, n_refine)

    for it in range(n_iter):
        C12 = p2p_to_fmap(T21, phi_1, phi_2, m2)
        C21 = p2p_to_fmap(T12, phi_2, phi_1, m1)
        C12 = C12 @ _orthogonal(C21 @ C12)
        C21 = C21 @ _orthogonal(C12 @ C21)
        # bijectivity: x ~ y when C12 takes x to y AND C21 takes y back to x
        # y1 = [phi_1 C12^T, phi_1], y2 = [phi_2, phi_2 C21^T]: y1 . y2 = phi_1 (C12^T + C21) phi_2^T,
        # so the 2k-dimensional search is one k-dimensional product plus the norms
        a1, a2 = phi_1 @ C12.T, phi_2 @ C21.T
        sq_1 = np.einsum("ij,ij->i", a1, a1) + np.einsum("ij,ij->i", phi_1, phi_1)
        sq_2 = np.einsum("ij,ij->i", phi_2, phi_2) + np.einsum("ij,ij->i", a2, a2)
        T12, T21 = nearest_both_gram(phi_1 @ (C12.T + C21), phi_2, sq_1, sq_2)
        T21, T12 = refine_pmaps(T21, T12, s1, s2, n_refine)
        # bijective ICP: align each shape with its own round trip
        C1 = _orthogonal(p2p_to_fmap(T21[T12], phi_1, phi_1, m1))
        C2 = _orthogonal(p2p_to_fmap(T12[T21], phi_2, phi_2, m2))
        y2 = np.hstack([phi_1[T21] @ C1.T, phi_2])
        y1 = np.hstack([phi_1, phi_2[T12] @ C2.T])
        T12, T21 = nearest_both(y1, y2)
        T21, T12 = refine_pmaps(T21, T12, s1, s2, n_refine)
        if smooth_all:
            T12 = _smooth_torn(T12, s1, s2, everywhere=True)
            T21 = _smooth_torn(T21, s2, s1, everywhere=True)
        log.debug(
            "bcicp iter %d: coverage 1->2 %.3f, 2->1 %.3f", it, _coverage(T12, s2.n), _coverage(T21, s1.n)
        )
    C12 = p2p_to_fmap(T21, phi_1, phi_2, m2)
    return C12, T12, T21
