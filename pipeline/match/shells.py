"""Off the isometric path: a coarse-to-fine extrinsic alignment of the two shapes, and the
energy that chooses between the maps it and BCICP give (docs/architecture.md, "Match").

Why (measured on the model -> variant pairs, `fmgrasp bench match --targets variants`):
between objects of one kind whose proportions differ (pliers with 29 % longer handles),
the functional map and every refinement built on it are isometric *from the limb tips*:
the tips match, the map slides along the longer handle and the body absorbs the length
difference. Local steps (ICP, BCICP, harmonic smoothing) keep a smooth slide: it is their
fixed point. Two things help:

- `shell_align`, after Smooth Shells (Eisenberger, Lähner, Cremers 2020) but started
  from the map at hand instead of a search over rigid poses: at each size K of a
  schedule, the two shapes are low-passed to their first K eigenfunctions ("shells"),
  the source shell is moved by a rigid fit plus a smooth displacement (K coefficients
  per axis, penalized by the eigenvalues) onto the target shell's matched points, and
  the points are matched again by nearest neighbours in a product space of the moved
  coordinates, the shells' normals, the current spectral embedding and the WKS
  descriptors. Low-passing a slide's displacement turns its step into a ramp — a
  proportional stretch — so the coarse levels pull the junctions into place;
- `dirichlet_energy`, the map's stretching: sum over the edges of one shape of the
  squared length of their images (capped), over that of the edges themselves, both
  directions added. Among the maps between two bars with matched ends the proportional
  one has the least, and a twisted or folded map has more. shell_align alone breaks
  coiled cables and bellows (it needs the shapes' layouts to be near each other) and the
  energy turns those down; on the 40 model -> variant pairs it kept the better map of
  the two but on pipe-c d3 and cable-b d0 (worse by 0.011 and 0.001, the README's table;
  the rigid candidate, `RIGID_SMOOTHNESS`, has since taken cable-b d0 to 0.028).

All arrays are of the unit-area meshes the bases live on (`SpectralBasis`).
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry import euler_characteristic, kabsch, vertex_normals
from pipeline.match.laplacian import SpectralBasis
from pipeline.match.refine import mesh_edges, nearest_both, p2p_to_fmap

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 3

#: Shell sizes, coarse to fine: from blobs (6) to where the shells keep the limbs' shape.
SCHEDULE = (6, 8, 10, 13, 16, 20, 25, 30, 40)
#: Weights of the product space, in units of the unit-area coordinates (~0.1 a vertex):
#: normals a little, the spectral embedding barely (it follows the map, so it would hold
#: the slide), the WKS (fixed on each shape, row norm ~7) enough to keep a round head
#: from spinning on its neck.
W_NORMAL = 0.1
W_SPECTRAL = 0.01
W_DESCRIPTOR = 0.2
#: The displacement's penalty per unit eigenvalue: 0.1 lets whole limbs stretch and
#: bend but not a step along them (1e-2 leaves pliers-b's slide at 0.049, 0.1 takes it
#: to 0.042).
SMOOTHNESS = 0.1
#: A second candidate between shapes of other sizes: the penalty so high that only the
#: rigid fit moves the shells (a unit-area shape's eigenvalues up to K = 40 are ~50-500).
#: It takes pliers-b d1/d2 from 0.042 to 0.031 (ground truth) where the displacement
#: stops at the slide, but it breaks pipe-b d1 (0.018 -> 0.031), so it is one more
#: candidate for the energy to judge, not a replacement. It runs only where the surface
#: areas differ by more than RIGID_AREA_GATE (|ln(area_2 / area_1)|): a deformed copy
#: keeps its area, and on such pairs the energy misjudged it - Table I's closed pliers
#: (scan bridged, areas 2.8 % apart) took the rigid map at energy 2.54 against BCICP's
#: 2.56 and error 0.024 against 0.019, and lost a trial. Table I's 48 scanned targets
#: differ from their model by at most 3.5 %, the variants it improved by 6.7-26 %. Nor
#: does it run where the two meshes' Euler characteristics differ: on the scanned
#: pliers-c d4, whose closed handles the scan fused (chi -4 against the model's 2), it
#: won on energy at error 0.070 against 0.054.
RIGID_SMOOTHNESS = 10.0
RIGID_AREA_GATE = 0.05
N_INNER = 2  # fit-and-match rounds per shell size
#: An edge's image counts up to 3 mean edge lengths (squared: 9). Uncapped, a scanned
#: cable whose BCICP map tore a few vertices (energy 47, error 0.036) lost to a shell map
#: of error 0.142 in Table I; capped at 9 (or 4) the energy chose right on 10 of 12 pairs
#: where the two maps differ most, uncapped on 7.
CAP = 9.0
#: `fm` runs the shell candidate only when the BCICP map stretches more than this. On
#: the dataset's own (near-isometric) pairs at 3000 vertices the BCICP map's energy is
#: 2.37-2.50 on ground truth (2.36-2.78 scanned) and the candidate changed no error by
#: more than 0.0001 but one (scanned teddy d3, 0.0192 -> 0.0179, at 2.475); on the model
#: -> variant pairs where it helped most it is 2.51-2.73 (pliers-b, pliers-c, pipe-b d1).
#: Below the gate a pair costs BCICP alone (about half of the time with the candidate).
GATE = 2.5


def candidates(area_1: float, faces_1: np.ndarray, n_1: int, area_2: float, faces_2: np.ndarray,
               n_2: int) -> tuple[float, ...]:
    """The smoothness of each shell candidate for a pair of meshes (areas as given, faces
    (m, 3), vertex counts): SMOOTHNESS, and RIGID_SMOOTHNESS too between shapes of other
    sizes but one topology (RIGID_SMOOTHNESS says why). The area test comes first: it is
    free, the Euler characteristics cost ~25 ms a mesh."""
    if abs(np.log(area_2 / area_1)) <= RIGID_AREA_GATE:
        return (SMOOTHNESS,)
    if euler_characteristic(n_1, faces_1) != euler_characteristic(n_2, faces_2):
        return (SMOOTHNESS,)
    return (SMOOTHNESS, RIGID_SMOOTHNESS)


def shell_align(
    basis_1: SpectralBasis,
    basis_2: SpectralBasis,
    vertices_1: np.ndarray,
    faces_1: np.ndarray,
    vertices_2: np.ndarray,
    faces_2: np.ndarray,
    p2p_12: np.ndarray,
    p2p_21: np.ndarray,
    descr_1: np.ndarray,
    descr_2: np.ndarray,
    *,
    schedule: tuple[int, ...] = SCHEDULE,
    smoothness: float = SMOOTHNESS,
) -> tuple[np.ndarray, np.ndarray]:
    """Coarse-to-fine extrinsic alignment from the maps given; returns (p2p_12 (n1,), p2p_21 (n2,)).

    vertices_* : (n, 3) unit-area, centred (the bases' meshes); faces_* outward-wound
    descr_*    : (n, d) descriptors of each shape (WKS), the same d
    smoothness : the displacement's penalty per unit eigenvalue (`SMOOTHNESS`, `RIGID_SMOOTHNESS`)
    """
    m1, m2 = basis_1.mass, basis_2.mass
    T12, T21 = np.asarray(p2p_12), np.asarray(p2p_21)
    for K in schedule:
        phi_1, phi_2 = basis_1.evecs[:, :K], basis_2.evecs[:, :K]
        shell_1 = phi_1 @ (phi_1.T @ (m1[:, None] * vertices_1))
        shell_2 = phi_2 @ (phi_2.T @ (m2[:, None] * vertices_2))
        emb_2 = np.hstack([shell_2, W_NORMAL * vertex_normals(shell_2, faces_2), W_SPECTRAL * phi_2,
                           W_DESCRIPTOR * descr_2])
        # the parts of the displacement's normal equations that do not depend on the map
        mass_gram = phi_1.T @ (m1[:, None] * phi_1)
        penalty = smoothness * np.diag(basis_1.evals[:K])
        weights = np.concatenate([m2, m1])  # both directions' pairs, each by its vertex's area
        for _ in range(N_INNER):
            pairs_1 = np.concatenate([shell_1[T21], shell_1])
            pairs_2 = np.concatenate([shell_2, shell_2[T12]])
            T = kabsch(pairs_1, pairs_2, weights)
            moved = shell_1 @ T[:3, :3].T + T[:3, 3]
            # the displacement phi_1 @ tau (tau (K, 3)) that best carries the moved
            # shell onto its matches: a K x K least-squares solve
            rows = phi_1[T21]
            gram = rows.T @ (m2[:, None] * rows) + mass_gram + penalty
            rhs = rows.T @ (m2[:, None] * (shell_2 - moved[T21])) + phi_1.T @ (m1[:, None] * (shell_2[T12] - moved))
            moved = moved + phi_1 @ np.linalg.solve(gram, rhs)
            C_12 = p2p_to_fmap(T21, phi_1, phi_2, m2)
            emb_1 = np.hstack([moved, W_NORMAL * vertex_normals(moved, faces_1), W_SPECTRAL * (phi_1 @ C_12.T),
                               W_DESCRIPTOR * descr_1])
            T12, T21 = nearest_both(emb_1, emb_2)
    return T12, T21


def dirichlet_energy(p2p_12: np.ndarray, p2p_21: np.ndarray, vertices_1: np.ndarray, faces_1: np.ndarray,
                     vertices_2: np.ndarray, faces_2: np.ndarray) -> float:
    """The two maps' stretching (module docstring): Σ_edges min(|image|², CAP · mean |edge|²) / Σ_edges |edge|²,
    both ways summed.

    vertices_* : (n, 3) in one scale (unit area each); 2 for the identity, ~2.4 for a
    near-isometry at 3000 vertices (nearest-vertex maps stretch some edges from 0 to one
    edge). The cap makes a torn edge cost what a fold does, so that a handful of torn
    vertices cannot outweigh a whole limb's slide.
    """
    def one_way(p, v_from, f_from, v_to):
        e = mesh_edges(len(v_from), f_from)
        image = v_to[p[e[:, 0]]] - v_to[p[e[:, 1]]]
        edge = v_from[e[:, 0]] - v_from[e[:, 1]]
        image_sq, edge_sq = np.einsum("ij,ij->i", image, image), np.einsum("ij,ij->i", edge, edge)
        return float(np.minimum(image_sq, CAP * edge_sq.mean()).sum() / edge_sq.sum())

    return one_way(p2p_12, vertices_1, faces_1, vertices_2) + one_way(p2p_21, vertices_2, faces_2, vertices_1)
