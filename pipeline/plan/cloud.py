"""The planner's view of the object: a voxel-down-sampled cloud with outward normals,
sampled from the mesh's surface (not its vertices, whose spacing is the mesher's).

Everything here is independent of the order of the mesh's vertices, faces and face
corners: samples are generated from canonically rotated faces and reduced in a canonical
order, so a permuted mesh gives the same cloud to the byte.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry import face_normals, orient_outward

#: Bump when this module's results change (it enters the plan stage's cache key).
VERSION = 1

#: Sub-triangle spacing of the surface samples, as a fraction of the voxel: each voxel
#: then averages several samples, so its centroid and normal are smooth.
SAMPLES_PER_VOXEL_EDGE = 2.0
#: A face is split into at most this many sub-triangles per edge (s^2 samples).
MAX_FACE_SPLITS = 64
#: A voxel whose faces' normals agree less than this (|mean normal|) holds both sides of
#: a part thinner than the voxel, or a sharp crease: an obstacle, but no contact.
MIN_COHERENCE = 0.5


@dataclass(frozen=True, eq=False)
class Cloud:
    """points    : (k, 3) float64, voxel centroids of the surface samples
    normals   : (k, 3) float64, unit outward normals (area-weighted face normals; zero
                where they cancel)
    coherence : (k,) float64 in [0, 1], length of the area-weighted mean normal: 1 on a
                flat patch, lower across creases and where a thin part's two sides meet
    area      : (k,) float64 m², the surface area each point stands for
    """

    points: np.ndarray
    normals: np.ndarray
    coherence: np.ndarray
    area: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def _canonical_corners(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m, 3) int64: each face rotated (orientation kept) to start at its corner that comes
    first in lexicographic (x, y, z) order, so sampling does not see the corner order."""
    rank = np.empty(len(vertices), np.int64)
    rank[np.lexsort(vertices.T[::-1])] = np.arange(len(vertices))
    first = np.argmin(rank[faces], axis=1)
    idx = (first[:, None] + np.arange(3)[None, :]) % 3
    return np.take_along_axis(faces, idx, axis=1)


def _barycentric_centroids(s: int) -> np.ndarray:
    """(s^2, 3) float64: barycentric coordinates of the centroids of the s^2 congruent
    sub-triangles of a triangle split s times per edge (each carries area / s^2)."""
    i, j = np.meshgrid(np.arange(s), np.arange(s), indexing="ij")
    up = (i + j) <= s - 1
    down = (i + j) <= s - 2
    uv = np.concatenate([np.stack([i[up] + 1 / 3, j[up] + 1 / 3], 1),
                         np.stack([i[down] + 2 / 3, j[down] + 2 / 3], 1)]) / s
    return np.column_stack([1.0 - uv.sum(1), uv])


def surface_samples(vertices: np.ndarray, faces: np.ndarray, spacing: float):
    """Evenly spread samples of a triangle surface.

    vertices : (n, 3) float64; faces : (m, 3) int64; spacing : m, largest sub-edge length
    returns (points (s, 3) float64, normals (s, 3) float64 unit face normals,
             weights (s,) float64 area each sample stands for)
    """
    f = _canonical_corners(vertices, faces)
    tri = vertices[f]  # (m, 3, 3)
    edge = np.linalg.norm(tri - tri[:, [1, 2, 0]], axis=2).max(1)
    splits = np.clip(np.ceil(edge / spacing), 1, MAX_FACE_SPLITS).astype(np.int64)
    fn = face_normals(vertices, f)
    area2 = np.linalg.norm(fn, axis=1)
    keep = area2 > 0.0  # degenerate faces have no normal and no area
    unit = np.zeros_like(fn)
    unit[keep] = fn[keep] / area2[keep, None]
    points, normals, weights = [], [], []
    for s in np.unique(splits[keep]):
        sel = np.flatnonzero(keep & (splits == s))
        bary = _barycentric_centroids(int(s))  # (s^2, 3)
        points.append(np.einsum("kc,mcd->mkd", bary, tri[sel]).reshape(-1, 3))
        normals.append(np.repeat(unit[sel], len(bary), axis=0))
        weights.append(np.repeat(0.5 * area2[sel] / len(bary), len(bary)))
    if not points:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    return np.concatenate(points), np.concatenate(normals), np.concatenate(weights)


def voxel_reduce(points: np.ndarray, normals: np.ndarray, weights: np.ndarray, voxel: float):
    """One weighted centroid and one normalized weighted normal per occupied voxel.

    points, normals : (s, 3) float64; weights : (s,) float64; voxel : m
    returns (points (k, 3), normals (k, 3), coherence (k,) = |weighted mean normal|,
    weight (k,) summed), voxels in lexicographic order of their index
    """
    key = np.floor(points / voxel).astype(np.int64)
    # Canonical reduction order (voxel, then position): sums do not depend on input order.
    order = np.lexsort((points[:, 2], points[:, 1], points[:, 0], key[:, 2], key[:, 1], key[:, 0]))
    key, points, normals, weights = key[order], points[order], normals[order], weights[order]
    new = np.r_[True, (key[1:] != key[:-1]).any(1)]
    group = np.cumsum(new) - 1
    k = int(group[-1]) + 1 if len(group) else 0
    w = np.bincount(group, weights, minlength=k)
    centroid = np.stack([np.bincount(group, weights * points[:, d], minlength=k) for d in range(3)], 1) / w[:, None]
    nsum = np.stack([np.bincount(group, weights * normals[:, d], minlength=k) for d in range(3)], 1)
    norm = np.linalg.norm(nsum, axis=1)
    unit = np.zeros_like(nsum)
    ok = norm > 1e-12 * w  # opposite faces in one voxel may cancel exactly: no normal
    unit[ok] = nsum[ok] / norm[ok, None]
    return centroid, unit, np.minimum(norm / w, 1.0), w


def sample_cloud(vertices: np.ndarray, faces: np.ndarray, voxel: float) -> Cloud:
    """The voxel-down-sampled surface cloud of a mesh, with outward normals.

    vertices : (n, 3) float64; faces : (m, 3) int64 (a closed mesh is re-wound outward if
    it is inside out); voxel : m
    """
    f, _ = orient_outward(vertices, faces)
    p, n, w = surface_samples(vertices, f, voxel / SAMPLES_PER_VOXEL_EDGE)
    return Cloud(*voxel_reduce(p, n, w, voxel))



def centre_of_mass(cloud: Cloud) -> np.ndarray:
    """(3,) float64: the centroid of the solid a closed surface cloud bounds (uniform
    density), by the divergence theorem: V = (1/3)∮ x·n dS, ∫ x dV = (1/4)∮ x (x·n) dS;
    the surface's area centroid when it bounds no volume. Computed from the cloud, not
    the mesh, so that it does not depend on the order of faces."""
    origin = cloud.points.mean(0) if len(cloud) else np.zeros(3)
    x = cloud.points - origin
    flux = np.einsum("ij,ij->i", x, cloud.normals) * cloud.coherence * cloud.area  # x·n dS
    volume = flux.sum() / 3.0
    if abs(volume) <= 1e-12 * max(float(cloud.area.sum()), 1e-300) ** 1.5:
        return origin + (x * cloud.area[:, None]).sum(0) / max(float(cloud.area.sum()), 1e-300)
    return origin + (x * flux[:, None]).sum(0) / (4.0 * volume)
