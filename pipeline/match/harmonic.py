"""Harmonic landmark coordinates: a candidate map that stretches limbs in proportion
(docs/architecture.md, "Match").

Why: between objects of one kind whose proportions differ, the spectral map and BCICP
slide along a limb whose share of the surface changed (`pipeline.match.shells` says
how). A harmonic function is linear in arc length along a tube whatever the tube's
length, so functions that are harmonic between matched limb tips give both shapes one
proportional coordinate along every limb. The candidate:

1. the extremities of each shape: vertices whose average geodesic distance (to farthest-
   point samples) is largest within EXTREMITY_RADIUS - the tips of limbs, handles, plugs;
2. landmark pairs: a source extremity and the target extremity nearest its image, kept
   where the inverse map takes that one back near it (both within PAIR_RADIUS);
3. on each shape, one harmonic function per landmark (1 on its patch, 0 on the others');
4. each vertex moves to the vertex of the other shape whose harmonic coordinates it
   shares, near its current image: a nearest neighbour in [H, sqrt(STAY) x] space
   (unit-area coordinates), so it slides along a limb (where H varies) but not round
   it (where H does not);
5. BCICP from that map (`fm` runs it), and the candidate is kept where its Dirichlet
   energy is lower than the map's by more than MARGIN.

Measured on the model -> variant pairs (`fmgrasp bench match --targets variants --methods
fm`, before -> with it; README): ground truth mean 0.0247 -> 0.0236, 16 of 40 pairs
better (cable-b d1 0.0444 -> 0.0409, pipe-c d4 0.0422 -> 0.0393), 1 worse (pliers-c d4
0.0152 -> 0.0158); scanned mean 0.0287 -> 0.0276, 8 of 38 better (cable-b d2 0.045 ->
0.036), 1 worse (cable-c d4 0.0305 -> 0.0318). `fm` runs it only between shapes that
are not one shape deformed (`applies`), so the dataset's own pairs keep their maps.

The fraction candidate (`fraction_align`) is the same slide in other coordinates: for
each paired tip a, d(a, x) / (d(a, x) + d(x, c)), the fraction of the way from the tip to
the shape's centre c (its vertex of least average geodesic distance): 0 at the tip, 1 at
the centre, whatever the branch's length. It is not better than the harmonic coordinates
everywhere (on a star with one branch lengthened, each agrees between the two stars to
within 0.01-0.04 along that branch, the fraction nearer the hub, the harmonic nearer the
tip); it is another start for BCICP, and the energy judges it. Measured after the
harmonic candidate: README, "Objects of one kind".

All arrays are of the unit-area meshes the bases live on (`SpectralBasis`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree

from pipeline.geometry import euler_characteristic
from pipeline.match.laplacian import SpectralBasis, laplacian
from pipeline.match.refine import farthest_points, mesh_edges
from pipeline.match.shells import RIGID_AREA_GATE

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 2

#: An extremity tops the average geodesic distance within this radius (unit area: a
#: limb is ~0.3-1 long): the pliers' four tips, the teddy's hands, feet and head.
EXTREMITY_RADIUS = 0.15
#: Average geodesic distance from this many farthest-point samples (not from every vertex).
N_SAMPLES = 40
#: A landmark's patch, where its harmonic function is held at 1 (a point would make it a
#: spike: a point has no capacity on a surface).
PATCH_RADIUS = 0.03
#: A source extremity and a target one pair when each lies within this (geodesic) of the
#: other's image.
PAIR_RADIUS = 0.1
#: Weight of staying near the current image, against the harmonic coordinates (0.01-10
#: tried: at 0.1 and below the vertices scatter, energy 3.2+; at 3 and above they barely
#: move; 1 gave the errors above; with the margin and the gates, on the 40 ground-truth
#: variant pairs, 0.5 / 1 / 2 gave mean errors 0.0236 / 0.0236 / 0.0241 and 4 / 3 / 3
#: pairs above 0.04).
STAY = 1.0
#: `fm` keeps the candidate only where its Dirichlet energy is lower by more than this.
#: Where it is lower by less, the candidate was as often worse as better: on the pliers-b
#: pairs (four branches, whose junction's harmonic value moves with the handles' length,
#: so the coordinates are not proportional there) and teddy-b d3 the worse maps won by
#: 0.0005-0.006 (scanned pliers-b d1 0.034 -> 0.046); of the better ones only ground-truth
#: cable-b d2 (0.006) and small gains (<= 0.003 in error) won by as little.
MARGIN = 0.007
#: The fraction candidate has the same margin: kept wherever its energy was lower at
#: all, it broke ground-truth cable-b d3 (0.0333 -> 0.0454, lower by 0.004; on a cable
#: the centre lies anywhere along the lead).
#: `fm`'s landmark candidates, in the order it tries them.
CANDIDATES = ("harmonic", "fraction")


#: `applies`: the shapes are not one shape deformed when the first N_SPECTRUM nonzero
#: eigenvalues of their unit-area Laplacians differ by more than this (mean |log ratio|).
#: Near-isometries keep the spectrum: the dataset's deformations, ground truth 0.001-0.035
#: and scanned 0.007-0.044 (Table I's 48 targets); the variants 0.041-0.20 (ground truth)
#: and 0.039-0.24 (scanned), 0.06 and above but teddy-c's (0.039-0.053). It lets pairs of
#: one area but other proportions in (pipe-c: other module lengths, 0.7 % in area, 0.085).
SPECTRAL_GATE = 0.06
N_SPECTRUM = 20


def spectral_distance(evals_1: np.ndarray, evals_2: np.ndarray, n: int = N_SPECTRUM) -> float:
    """Mean |log(mu_i / lambda_i)| over the first n nonzero eigenvalues of two unit-area
    spectra (each (k,), ascending, the first the constant's 0)."""
    m = min(n + 1, len(evals_1), len(evals_2))
    return float(np.abs(np.log(evals_2[1:m] / evals_1[1:m])).mean())


def applies(basis_1: SpectralBasis, faces_1: np.ndarray, basis_2: SpectralBasis, faces_2: np.ndarray) -> bool:
    """Whether `fm` tries the candidate: two shapes of one topology (Euler characteristic;
    on scans whose closed handles fused the energy misjudges candidates, `shells`) that
    are not one shape deformed - their areas differ by more than shells.RIGID_AREA_GATE
    or their spectra by more than SPECTRAL_GATE."""
    other = (abs(np.log(basis_2.area / basis_1.area)) > RIGID_AREA_GATE
             or spectral_distance(basis_1.evals, basis_2.evals) > SPECTRAL_GATE)
    if not other:  # the free tests first: the Euler characteristics cost ~25 ms a mesh
        return False
    return euler_characteristic(basis_1.n_vertices, faces_1) == euler_characteristic(basis_2.n_vertices, faces_2)


def edge_graph(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """(n, n) symmetric sparse graph of the mesh edges, weighted by their lengths: the
    matrix `geometry.vertex_adjacency(n, faces, lengths)` gives, from `mesh_edges`'
    integer sort (that one's row sort of the edges costs ~40 ms at 3000 vertices)."""
    n = len(vertices)
    e = mesh_edges(n, faces)
    length = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)
    half = sp.coo_matrix((length, (e[:, 0], e[:, 1])), shape=(n, n))
    return (half + half.T).tocsr()


def average_geodesic_distance(vertices: np.ndarray, graph: sp.csr_matrix) -> np.ndarray:
    """(n,) each vertex's mean edge-graph distance to N_SAMPLES farthest-point samples."""
    samples = farthest_points(vertices, min(N_SAMPLES, len(vertices)))
    return dijkstra(graph, indices=samples).mean(axis=0)


def extremities(vertices: np.ndarray, graph: sp.csr_matrix, radius: float = EXTREMITY_RADIUS,
                agd: np.ndarray | None = None) -> np.ndarray:
    """(e,) int64 vertex indices, the most extreme first: local maxima of the average
    geodesic distance `agd` (`average_geodesic_distance`, computed when None) within
    `radius`."""
    if agd is None:
        agd = average_geodesic_distance(vertices, graph)
    # each vertex's largest neighbour value, from the graph's rows (one piece: none is empty)
    ring_max = np.maximum(agd, np.maximum.reduceat(agd[graph.indices], graph.indptr[:-1]))
    candidates = np.flatnonzero(agd >= ring_max)  # the 1-ring maxima, then the wider test
    candidates = candidates[np.argsort(-agd[candidates], kind="stable")]
    balls = dijkstra(graph, indices=candidates, limit=radius)
    keep = [c for c, ball in zip(candidates, balls) if agd[c] >= agd[np.isfinite(ball)].max()]
    return np.asarray(keep, dtype=np.int64)


def pair_landmarks(x_1: np.ndarray, x_2: np.ndarray, graph_1, graph_2, p2p_12: np.ndarray,
                   p2p_21: np.ndarray, radius: float = PAIR_RADIUS) -> tuple[np.ndarray, np.ndarray]:
    """(l_1, l_2): extremities of shape 1 and 2 (x_1, x_2) that the maps pair, one to one:
    x_2's nearest (geodesic) to p2p_12[a] for each a of x_1, kept where that one is
    within `radius` of p2p_12[a] and p2p_21 of it within `radius` of a."""
    if len(x_1) == 0 or len(x_2) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    from_2 = dijkstra(graph_2, indices=x_2)  # (e2, n2)
    from_1 = dijkstra(graph_1, indices=x_1)  # (e1, n1)
    l_1, l_2 = [], []
    for i, a in enumerate(x_1):
        j = int(np.argmin(from_2[:, p2p_12[a]]))
        b = x_2[j]
        if b in l_2 or from_2[j, p2p_12[a]] > radius or from_1[i, p2p_21[b]] > radius:
            continue
        l_1.append(a)
        l_2.append(b)
    return np.asarray(l_1, dtype=np.int64), np.asarray(l_2, dtype=np.int64)


def harmonic_coordinates(vertices: np.ndarray, faces: np.ndarray, graph: sp.csr_matrix,
                         landmarks: np.ndarray, patch_radius: float = PATCH_RADIUS) -> np.ndarray:
    """(n, L) one harmonic function per landmark: 1 on the vertices within patch_radius
    (geodesic) of it, 0 on the other landmarks' patches, harmonic (cotangent Laplacian)
    everywhere else. Where the patches are disjoint (extremities lie EXTREMITY_RADIUS
    apart) the L functions sum to 1 at every vertex."""
    n = len(vertices)
    stiffness = sp.csr_matrix(laplacian(vertices, faces)[0])
    near = np.isfinite(dijkstra(graph, indices=landmarks, limit=patch_radius))  # (L, n)
    held = near.any(axis=0)
    H = near.T.astype(float)  # the held values; the free rows are solved for
    free, fixed = np.flatnonzero(~held), np.flatnonzero(held)
    if len(free):
        lu = splu(sp.csc_matrix(stiffness[free][:, free]))
        H[free] = lu.solve(-(stiffness[free][:, fixed] @ H[fixed]))
    return H


def slide(p2p_21: np.ndarray, H_1: np.ndarray, H_2: np.ndarray, vertices_1: np.ndarray,
          stay: float = STAY) -> np.ndarray:
    """(n2,) new p2p_21: each vertex of shape 2 to the vertex of shape 1 nearest in
    [H, sqrt(stay) x], x_1 of its current image standing in for its own position."""
    w = np.sqrt(stay)
    points = np.hstack([H_1, w * vertices_1])
    queries = np.hstack([H_2, w * vertices_1[p2p_21]])
    return cKDTree(points).query(queries)[1].astype(np.int64)


def fraction_coordinates(graph: sp.csr_matrix, landmarks: np.ndarray, centre: int) -> np.ndarray:
    """(n, L) for each landmark a, d(a, x) / (d(a, x) + d(x, c)): 0 at a, 1 at the centre c,
    in proportion along the branch between them whatever its length (edge-graph
    distances)."""
    D = dijkstra(graph, indices=np.append(landmarks, centre))  # (L + 1, n)
    to_centre = D[-1]
    return (D[:-1] / np.maximum(D[:-1] + to_centre, 1e-12)).T


def _paired(vertices_1, faces_1, vertices_2, faces_2, p2p_12, p2p_21):
    """Per shape (graph, agd), and the paired extremities (l_1, l_2)."""
    graph_1, graph_2 = edge_graph(vertices_1, faces_1), edge_graph(vertices_2, faces_2)
    agd_1, agd_2 = average_geodesic_distance(vertices_1, graph_1), average_geodesic_distance(vertices_2, graph_2)
    x_1 = extremities(vertices_1, graph_1, agd=agd_1)
    x_2 = extremities(vertices_2, graph_2, agd=agd_2)
    l_1, l_2 = pair_landmarks(x_1, x_2, graph_1, graph_2, p2p_12, p2p_21)
    return (graph_1, agd_1), (graph_2, agd_2), l_1, l_2


def harmonic_align(vertices_1: np.ndarray, faces_1: np.ndarray, vertices_2: np.ndarray, faces_2: np.ndarray,
                   p2p_12: np.ndarray, p2p_21: np.ndarray, *, stay: float = STAY):
    """Steps 1-4 of the module docstring; returns (p2p_12 (n1,), p2p_21 (n2,), n landmarks),
    or None where fewer than two landmarks pair (one harmonic function would be constant).

    vertices_* : (n, 3) unit-area, centred (the bases' meshes)
    """
    (graph_1, _), (graph_2, _), l_1, l_2 = _paired(vertices_1, faces_1, vertices_2, faces_2, p2p_12, p2p_21)
    if len(l_1) < 2:
        return None
    H_1 = harmonic_coordinates(vertices_1, faces_1, graph_1, l_1)
    H_2 = harmonic_coordinates(vertices_2, faces_2, graph_2, l_2)
    T21 = slide(p2p_21, H_1, H_2, vertices_1, stay)
    T12 = slide(p2p_12, H_2, H_1, vertices_2, stay)
    return T12, T21, len(l_1)


def fraction_align(vertices_1: np.ndarray, faces_1: np.ndarray, vertices_2: np.ndarray, faces_2: np.ndarray,
                   p2p_12: np.ndarray, p2p_21: np.ndarray, *, stay: float = STAY):
    """The fraction candidate (module docstring): as `harmonic_align`, with each shape's
    `fraction_coordinates` about its centre (the vertex of least average geodesic
    distance) in place of the harmonic ones. Returns (p2p_12, p2p_21, n landmarks) or
    None where fewer than two landmarks pair."""
    (graph_1, agd_1), (graph_2, agd_2), l_1, l_2 = _paired(vertices_1, faces_1, vertices_2, faces_2, p2p_12, p2p_21)
    if len(l_1) < 2:
        return None
    F_1 = fraction_coordinates(graph_1, l_1, int(np.argmin(agd_1)))
    F_2 = fraction_coordinates(graph_2, l_2, int(np.argmin(agd_2)))
    T21 = slide(p2p_21, F_1, F_2, vertices_1, stay)
    T12 = slide(p2p_12, F_2, F_1, vertices_2, stay)
    return T12, T21, len(l_1)
