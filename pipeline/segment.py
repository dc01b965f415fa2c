"""The segment stage: k-means parts of a mesh and the choice of the region to grasp.

The paper segments the model mesh with k-means (N_C = 7) and lets the user pick one
cluster. Here the user is stood in for by a dataset part name: the chosen segment is
the one that overlaps that part most (docs/architecture.md, "Conventions": the only
place outside evaluation that may read part labels).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.errors import InvalidInputError, UnknownNameError
from pipeline.params import Params, param

VERSION = 1
DEFAULT_CLUSTERS = 7


@dataclass(frozen=True, eq=False)
class Segmentation:
    """labels    : (n,) int64, segment of each vertex, in [0, k)
    centroids : (k, 3) float64, mean vertex position of each segment
    """

    labels: np.ndarray
    centroids: np.ndarray

    @property
    def n_segments(self) -> int:
        return len(self.centroids)

    def sizes(self) -> np.ndarray:
        """(k,) int64: vertices per segment."""
        return np.bincount(self.labels, minlength=self.n_segments)

    def mask(self, segment: int) -> np.ndarray:
        """(n,) bool: the vertices of one segment."""
        if not 0 <= segment < self.n_segments:
            raise InvalidInputError(f"segment must be in [0, {self.n_segments - 1}], got {segment}")
        return self.labels == segment


def segment(vertices: np.ndarray, n_clusters: int = DEFAULT_CLUSTERS, seed: int = 0) -> Segmentation:
    """Seeded k-means on vertex positions.

    vertices : (n, 3) float64
    Segments are numbered in a canonical order (by centroid, x then y then z, on a 1 mm
    grid), so the numbering does not depend on k-means' internal cluster order.
    """
    from sklearn.cluster import KMeans

    v = np.asarray(vertices, np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InvalidInputError(f"vertices must have shape (n, 3), got {v.shape}")
    if not 1 <= n_clusters <= len(v):
        raise InvalidInputError(f"clusters must be in [1, {len(v)}], got {n_clusters}")
    km = KMeans(n_clusters=n_clusters, n_init=10, random_state=seed).fit(v)
    raw_centroids = np.array([v[km.labels_ == c].mean(0) for c in range(n_clusters)])
    order = np.lexsort(np.round(raw_centroids * 1000).T[::-1])  # x primary
    new_index = np.empty(n_clusters, np.int64)
    new_index[order] = np.arange(n_clusters)
    return Segmentation(labels=new_index[km.labels_].astype(np.int64), centroids=raw_centroids[order])


@dataclass(frozen=True)
class SegmentPart:
    """How one segment sits on the ground-truth parts (for display and region choice)."""

    segment: int
    vertices: int
    dominant_part: str
    purity: float  # fraction of the segment's vertices in its dominant part
    iou: float  # |segment ∩ part| / |segment ∪ part| for the dominant part
    composition: tuple[tuple[str, float], ...]  # (part, share of the segment), largest first


def part_overlap(seg: Segmentation, vertex_parts: np.ndarray, part_names: tuple[str, ...]) -> list[SegmentPart]:
    """vertex_parts : (n,) int, index into part_names of each mesh vertex."""
    iou = _iou_matrix(seg, vertex_parts, len(part_names))
    counts = _count_matrix(seg, vertex_parts, len(part_names))
    out = []
    for s in range(seg.n_segments):
        p = int(np.argmax(counts[s]))
        size = int(counts[s].sum())
        share = counts[s] / max(size, 1)
        composition = tuple((part_names[q], float(share[q])) for q in np.argsort(-share, kind="stable") if share[q] > 0)
        out.append(SegmentPart(s, size, part_names[p], float(share[p]), float(iou[s, p]), composition))
    return out


def choose_region(
    seg: Segmentation,
    region: int | str,
    vertex_parts: np.ndarray | None = None,
    part_names: tuple[str, ...] | None = None,
) -> int:
    """The chosen segment: an index as given, or the segment of highest IoU with a part.

    region       : segment index, or a part name (needs vertex_parts and part_names)
    vertex_parts : (n,) int, index into part_names of each vertex (ground truth)
    """
    if isinstance(region, (int, np.integer)) or (isinstance(region, str) and region.isdigit()):
        index = int(region)
        seg.mask(index)  # validates the range
        return index
    if vertex_parts is None or part_names is None:
        raise InvalidInputError("choosing a region by part name needs the mesh's part labels")
    named = tuple(part_names[1:]) if part_names and part_names[0] == "body" else tuple(part_names)
    if region not in named:
        raise UnknownNameError("part", region, named)
    iou = _iou_matrix(seg, vertex_parts, len(part_names))[:, part_names.index(region)]
    if iou.max() <= 0:
        raise InvalidInputError(f"no segment overlaps part {region!r}")
    return int(np.argmax(iou))


def _count_matrix(seg: Segmentation, vertex_parts: np.ndarray, n_parts: int) -> np.ndarray:
    """(k, n_parts) int64: vertices of segment s in part p."""
    vp = np.asarray(vertex_parts, np.int64)
    if vp.shape != seg.labels.shape:
        raise InvalidInputError(f"vertex_parts must have shape {seg.labels.shape}, got {vp.shape}")
    flat = seg.labels * n_parts + vp
    return np.bincount(flat, minlength=seg.n_segments * n_parts).reshape(seg.n_segments, n_parts)


def _iou_matrix(seg: Segmentation, vertex_parts: np.ndarray, n_parts: int) -> np.ndarray:
    counts = _count_matrix(seg, vertex_parts, n_parts)
    union = counts.sum(1, keepdims=True) + counts.sum(0, keepdims=True) - counts
    return counts / np.maximum(union, 1)


@dataclass(frozen=True)
class SegmentParams(Params):
    """k-means on the mesh's vertex positions (the paper's N_C = 7)."""

    clusters: int = param(DEFAULT_CLUSTERS, lo=1, hi=64, help="k-means clusters (the paper's N_C)")
    seed: int = param(0, lo=0, help="k-means seed")


@dataclass(frozen=True)
class RegionParams(Params):
    """The user's choice of region: a segment index, or a dataset part name standing in
    for the user who clicks a cluster (docs/architecture.md, "Conventions")."""

    choice: int | str = param(help="segment index, or a part name")

    def check(self) -> None:
        if isinstance(self.choice, int) and self.choice < 0:
            raise InvalidInputError(f"a region index must be >= 0, got {self.choice}")
        if isinstance(self.choice, str) and (not self.choice or self.choice.lstrip("-").isdigit()):
            raise InvalidInputError(f"a region is a segment index (an integer >= 0) or a part name, got {self.choice!r}")
