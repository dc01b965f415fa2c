"""Small synthetic shapes with exact ground truth, for tests and demos of matching.

Each shape is a template mesh (a smooth implicit surface, meshed by manifold3d's level
set) plus deformations that move its vertices, so vertex i is the same material point in
every deformation — like the dataset. Labels mark named parts for region accuracy.

- `bumpy_tube`: a capsule with a bump near one end (no intrinsic symmetry left but the
  mirror through the bump's plane); `bend_tube` bends it near-isometrically.
- `symmetric_figure`: a body with a head, a nose and two mirror-symmetric arms ("left"
  and "right", labels 1 and 2); `pose_figure` swings the arms and nods the head by smooth
  skinning. Only the orientation term can tell left from right.
- `star`: four capsules from a hub along +x, -x, +y, -y, of given lengths (branches that
  meet at one point, as the pliers' at the hinge).
"""

from __future__ import annotations

import numpy as np

from pipeline.types import Mesh


def _level_set(sdf, bounds, edge_length: float) -> Mesh:
    import manifold3d

    man = manifold3d.Manifold.level_set(lambda x, y, z: float(sdf(np.array([x, y, z]))), list(bounds), edge_length)
    mesh = man.to_mesh()
    v = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3]
    f = np.asarray(mesh.tri_verts, dtype=np.int64)
    return Mesh(v, f)


def _smooth_union(a: float, b: float, k: float) -> float:
    """Smooth max of two inside-positive fields (polynomial smooth-min of their negatives)."""
    h = max(k - abs(a - b), 0.0) / k
    return max(a, b) + h * h * k * 0.25


def bumpy_tube(length: float = 1.0, radius: float = 0.08, edge: float = 0.03) -> tuple[Mesh, np.ndarray]:
    """(template Mesh, labels (n,) int16): a capsule along x with a bump near x = +end.

    labels: 1 = the bump's end ("tip", the last 15 % of the length), 0 elsewhere.
    """
    half = length / 2
    bump_c = np.array([half - 0.12 * length, radius, 0.0])

    def sdf(p):
        q = p.copy()
        q[0] = np.clip(p[0], -half, half)
        capsule = radius - np.linalg.norm(p - np.array([q[0], 0.0, 0.0]))
        bump = 0.55 * radius - np.linalg.norm(p - bump_c)
        return _smooth_union(capsule, bump, 0.03)

    pad = radius * 2
    mesh = _level_set(sdf, (-half - pad, -pad, -pad, half + pad, pad + radius, pad), edge)
    labels = (mesh.vertices[:, 0] > half - 0.15 * length).astype(np.int16)
    return mesh, labels


def bend_tube(mesh: Mesh, angle: float) -> Mesh:
    """Bend the tube's x axis into a circular arc of total angle `angle` (radians) in the
    x-z plane; the centre line keeps its length, so the bend is near-isometric."""
    v = mesh.vertices
    length = v[:, 0].max() - v[:, 0].min()
    if abs(angle) < 1e-9:
        return mesh
    R = length / angle
    theta = v[:, 0] / R
    x = (R - v[:, 2]) * np.sin(theta)
    z = R - (R - v[:, 2]) * np.cos(theta)
    return Mesh(np.stack([x, v[:, 1], z], axis=1), mesh.faces)


# Geometry of the symmetric figure (body along z, arms along +-y, nose towards +x).
_BODY = np.array([0.0, 0.0, 0.0])
_HEAD = np.array([0.0, 0.0, 0.55])
_SHOULDER = 0.2
_ARM_LEN = 0.42


def symmetric_figure(edge: float = 0.035) -> tuple[Mesh, np.ndarray]:
    """(template Mesh, labels (n,) int16): mirror-symmetric in y. 1 = left arm (+y), 2 = right arm (-y)."""

    def capsule(p, a, b, r):
        ab = b - a
        t = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0)
        return r - np.linalg.norm(p - (a + t * ab))

    def sdf(p):
        body = 1.0 - np.linalg.norm((p - _BODY) / np.array([0.22, 0.26, 0.36]))
        body *= 0.22
        head = 0.2 - np.linalg.norm(p - _HEAD)
        nose = 0.07 - np.linalg.norm(p - (_HEAD + np.array([0.19, 0.0, -0.02])))
        arm_l = capsule(p, np.array([0.0, _SHOULDER, 0.15]), np.array([0.0, _SHOULDER + _ARM_LEN, 0.15]), 0.07)
        arm_r = capsule(p, np.array([0.0, -_SHOULDER, 0.15]), np.array([0.0, -_SHOULDER - _ARM_LEN, 0.15]), 0.07)
        d = _smooth_union(body, head, 0.06)
        d = _smooth_union(d, nose, 0.03)
        d = _smooth_union(d, arm_l, 0.05)
        return _smooth_union(d, arm_r, 0.05)

    mesh = _level_set(sdf, (-0.35, -0.8, -0.45, 0.35, 0.8, 0.8), edge)
    y = mesh.vertices[:, 1]
    labels = np.zeros(len(y), dtype=np.int16)
    labels[y > _SHOULDER + 0.1] = 1
    labels[y < -_SHOULDER - 0.1] = 2
    return mesh, labels


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def pose_figure(mesh: Mesh, left: float, right: float, nod: float = 0.0) -> Mesh:
    """Swing the left/right arm about its shoulder (radians, about the x axis) and nod the
    head (about the y axis), with smooth skinning weights: near-isometric except at joints."""
    v = mesh.vertices.copy()
    out = v.copy()
    for sign, angle in ((1.0, left), (-1.0, right)):
        pivot = np.array([0.0, sign * _SHOULDER, 0.15])
        w = 1.0 / (1.0 + np.exp(-(sign * v[:, 1] - _SHOULDER - 0.02) / 0.025))
        R = _rotation(np.array([1.0, 0.0, 0.0]), sign * angle)
        moved = (v - pivot) @ R.T + pivot
        out += w[:, None] * (moved - v)
    neck = np.array([0.0, 0.0, 0.36])
    w = 1.0 / (1.0 + np.exp(-(v[:, 2] - 0.38) / 0.03))
    R = _rotation(np.array([0.0, 1.0, 0.0]), nod)
    out += w[:, None] * (((v - neck) @ R.T + neck) - v)
    return Mesh(out, mesh.faces)


#: Five poses of the symmetric figure (left arm, right arm, head nod), in radians.
FIGURE_POSES = (
    (0.5, -0.3, 0.0),
    (-0.4, 0.6, 0.2),
    (0.9, 0.2, -0.2),
    (0.1, 0.9, 0.1),
    (-0.6, -0.2, 0.3),
)


#: `star`'s branch directions, in the order of its `lengths`.
STAR_DIRECTIONS = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])


def star(lengths=(0.6, 0.6, 0.6, 0.6), radius: float = 0.06, edge: float = 0.025) -> Mesh:
    """Four capsules of `radius` from a hub at the origin along STAR_DIRECTIONS, of these
    lengths (hub to the end of each axis), smoothly joined."""

    def sdf(p):
        d = -1.0
        for e, length in zip(STAR_DIRECTIONS, lengths):
            t = np.clip(p @ e, 0.0, length)
            d = _smooth_union(d, radius - np.linalg.norm(p - t * e), 0.03)
        return d

    pad = radius * 2
    return _level_set(sdf, (-lengths[1] - pad, -lengths[3] - pad, -pad, lengths[0] + pad, lengths[2] + pad, pad),
                      edge)
