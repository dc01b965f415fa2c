"""Quality of a correspondence against ground truth (evaluation only,
docs/architecture.md, "Conventions").

- Geodesic error of `p2p_21`, measured on shape 1 (the source) between the predicted and
  the true source vertex of every target vertex, divided by sqrt(area of shape 1) — the
  usual normalization of the functional-map literature (Kim et al. 2011).
  Distances are potpourri3d's heat-method geodesics (Crane et al. 2013, robust
  Laplacian, t = mean edge length squared), floored by the Euclidean chord: the heat
  method is within ~1 % of exact geodesics at range but smooths the distance near its
  source (a one-edge distance comes out ~20 % short, measured on a sphere), and a
  geodesic is never shorter than the chord, which is itself within a few % of it over a
  few edges. They never cut through the ambient space (a teddy's arm resting on its belly
  is still far). One heat solve per distinct true vertex; `SourceGeodesics` caches rows so
  that one source mesh serves many pairs and methods.
- Region accuracy of a part: the fraction of the part's source vertices whose `p2p_12`
  image lies inside the true part on the target.

Ground truth, by template-vertex lookup (works for any mesh whose vertices carry a
template index, scanned or remeshed, in whatever frame): source vertex i is the material
point of template vertex t1[i], target vertex j of t2[j]. The true source vertex of
target vertex j is the source vertex whose template vertex lies nearest, on the model
(deformation 0), to template vertex t2[j] — nearest by 3-D position on the model, which
is exact when t1 contains t2[j] and within one template edge otherwise. The part of a
mesh vertex is the label of its template vertex.
"""

from __future__ import annotations

import numpy as np
import potpourri3d as pp3d

from scipy.spatial import cKDTree

from pipeline.errors import InvalidInputError
from pipeline.geometry import face_areas
from pipeline.match.laplacian import validate_mesh
from pipeline.types import ObjectInstance

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1


class SourceGeodesics:
    """Geodesic distances on one mesh, built once and queried many times (rows cached).

    vertices : (n, 3), faces : (m, 3)
    """

    def __init__(self, vertices, faces):
        v, f = validate_mesh(vertices, faces, "geodesic mesh")
        self.n = len(v)
        self.vertices = v
        self.sqrt_area = float(np.sqrt(face_areas(v, f).sum()))
        self._solver = pp3d.MeshHeatMethodDistanceSolver(v, f)
        self._rows: dict[int, np.ndarray] = {}

    def rows(self, sources: np.ndarray) -> dict[int, np.ndarray]:
        for s in np.unique(sources):
            s = int(s)
            if s not in self._rows:
                self._rows[s] = np.asarray(self._solver.compute_distance(s), dtype=np.float64)
        return self._rows

    def pairs(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(len(a),) geodesic distance between vertices a[i] and b[i], in mesh units."""
        a = np.asarray(a, dtype=np.int64)
        b = np.asarray(b, dtype=np.int64)
        rows = self.rows(a)
        out = np.empty(len(a))
        order = np.argsort(a, kind="stable")
        sa = a[order]
        cuts = np.flatnonzero(np.r_[True, sa[1:] != sa[:-1], True])
        for lo, hi in zip(cuts[:-1], cuts[1:]):
            idx = order[lo:hi]
            out[idx] = rows[int(sa[lo])][b[idx]]
        chord = np.linalg.norm(self.vertices[a] - self.vertices[b], axis=1)
        return np.maximum(out, chord)


def geodesic_errors(geodesics_1: SourceGeodesics, p2p_21, true_21) -> np.ndarray:
    """(n2,) float64 per-target-vertex error d_1(p2p_21[j], true_21[j]) / sqrt(area_1)."""
    p2p_21 = np.asarray(p2p_21, dtype=np.int64)
    true_21 = np.asarray(true_21, dtype=np.int64)
    if p2p_21.shape != true_21.shape or p2p_21.ndim != 1:
        raise InvalidInputError(f"p2p_21 {p2p_21.shape} and true_21 {true_21.shape} must be equal 1-D shapes")
    for name, a in (("p2p_21", p2p_21), ("true_21", true_21)):
        if a.size and (a.min() < 0 or a.max() >= geodesics_1.n):
            raise InvalidInputError(f"{name} indices must lie in [0, {geodesics_1.n - 1}]")
    return geodesics_1.pairs(true_21, p2p_21) / geodesics_1.sqrt_area


def mean_geodesic_error(geodesics_1: SourceGeodesics, p2p_21, true_21) -> float:
    """Mean of `geodesic_errors`: the benchmark's headline number."""
    return float(geodesic_errors(geodesics_1, p2p_21, true_21).mean())


def region_accuracy(p2p_12, part_1, part_2) -> float:
    """Fraction of source vertices in the part whose image lies in the part on the target.

    p2p_12 : (n1,) int; part_1 : (n1,) bool (source part); part_2 : (n2,) bool (true part on target)
    """
    p2p_12 = np.asarray(p2p_12, dtype=np.int64)
    part_1 = np.asarray(part_1, dtype=bool)
    part_2 = np.asarray(part_2, dtype=bool)
    if part_1.shape != p2p_12.shape:
        raise InvalidInputError(f"part_1 {part_1.shape} must match p2p_12 {p2p_12.shape}")
    if not part_1.any():
        raise InvalidInputError("the part has no source vertices")
    if len(p2p_12) and (p2p_12.min() < 0 or p2p_12.max() >= len(part_2)):
        # a negative index would wrap around and count silently
        raise InvalidInputError(f"p2p_12 must index the {len(part_2)} target vertices, "
                                f"got [{p2p_12.min()}, {p2p_12.max()}]")
    return float(part_2[p2p_12[part_1]].mean())


def ground_truth_21(source_template, target_template, template_positions) -> np.ndarray:
    """(n2,) int64 true source vertex of every target vertex (module docstring)."""
    x0 = np.asarray(template_positions, dtype=np.float64)
    t1 = np.asarray(source_template, dtype=np.int64)
    t2 = np.asarray(target_template, dtype=np.int64)
    for name, t in (("source_template", t1), ("target_template", t2)):
        if t.ndim != 1 or (t.size and (t.min() < 0 or t.max() >= len(x0))):
            raise InvalidInputError(f"{name} must be 1-D indices into the {len(x0)} template vertices")
    return cKDTree(x0[t1]).query(x0[t2], k=1)[1].astype(np.int64)


def score_map(p2p_12, p2p_21, source_template, target_template, instance_0: ObjectInstance,
              geodesics: SourceGeodesics) -> tuple[np.ndarray, dict[str, float]]:
    """Score a map pair against template ground truth (module docstring).

    Returns errors_2 ((n2,) float64: each target vertex's geodesic error on the source,
    / sqrt(area)) and the region accuracy of every named part present on the source.
    """
    true_21 = ground_truth_21(source_template, target_template, instance_0.mesh.vertices)
    errors_2 = geodesic_errors(geodesics, p2p_21, true_21)
    labels_1 = instance_0.labels[np.asarray(source_template)]
    labels_2 = instance_0.labels[np.asarray(target_template)]
    accuracy = {
        part: region_accuracy(p2p_12, labels_1 == index, labels_2 == index)
        for index, part in enumerate(instance_0.part_names)
        if index > 0 and (labels_1 == index).any()
    }
    return errors_2, accuracy
