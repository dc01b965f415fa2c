"""Small watertight test shapes in the dataset's object frame (on z = 0, centred).

Imported by the other perception tests (`from test_sim_shapes import ...`); the tests
here check the shapes themselves.
"""

import numpy as np
import pytest
import trimesh

from pipeline.types import Mesh


def _on_table(tm: trimesh.Trimesh) -> Mesh:
    lo, hi = tm.bounds
    tm.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    return Mesh(tm.vertices, tm.faces)


def tube_mesh(path, radius: float, sides: int = 16) -> Mesh:
    """Closed tube (capped ends) of `radius` along a polyline `path` (k, 3)."""
    path = np.asarray(path, dtype=float)
    k = len(path)
    t = np.gradient(path, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    rings = []
    for i in range(k):
        a = np.cross(t[i], [0.0, 0.0, 1.0])
        if np.linalg.norm(a) < 1e-6:
            a = np.cross(t[i], [1.0, 0.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(t[i], a)
        ang = 2 * np.pi * np.arange(sides) / sides
        rings.append(path[i] + radius * (np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b))
    V = np.concatenate(rings + [path[:1], path[-1:]])
    F = []
    for i in range(k - 1):
        for j in range(sides):
            a0, a1 = i * sides + j, i * sides + (j + 1) % sides
            F += [[a0, a1, a1 + sides], [a0, a1 + sides, a0 + sides]]
    c0, c1 = k * sides, k * sides + 1
    last = (k - 1) * sides
    for j in range(sides):
        F += [[c0, (j + 1) % sides, j], [c1, last + j, last + (j + 1) % sides]]
    tm = trimesh.Trimesh(V, np.array(F), process=True)
    if tm.volume < 0:
        tm.invert()
    return _on_table(tm)


def box_mesh(extents=(0.12, 0.08, 0.06)) -> Mesh:
    return _on_table(trimesh.creation.box(extents=extents))


def torus_mesh(major=0.08, minor=0.025) -> Mesh:
    return _on_table(trimesh.creation.torus(major, minor, major_sections=48, minor_sections=24))


def capsule_mesh(radius=0.03, height=0.12) -> Mesh:
    tm = trimesh.creation.capsule(height=height, radius=radius, count=[24, 24])
    tm.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    return _on_table(tm)


def bent_tube_mesh(radius=0.006) -> Mesh:
    """A 12 mm cable-like tube lying on the table in an S-curve, 0.3 m long."""
    s = np.linspace(0.0, 1.0, 120)
    path = np.stack([0.3 * (s - 0.5), 0.06 * np.sin(2 * np.pi * s), np.full_like(s, radius)], 1)
    return tube_mesh(path, radius)



import pipeline.meshops as meshops  # noqa: E402


@pytest.mark.parametrize("make", [box_mesh, torus_mesh, capsule_mesh, bent_tube_mesh])
def test_shapes_are_closed_and_on_the_table(make):
    m = make()
    assert meshops.is_watertight(m.faces)
    assert abs(m.vertices[:, 2].min()) < 1e-9
    centre = (m.vertices.min(0) + m.vertices.max(0)) / 2
    assert np.abs(centre[:2]).max() < 1e-9


def test_bent_tube_is_a_thin_part():
    m = bent_tube_mesh()
    assert np.ptp(m.vertices[:, 2]) == pytest.approx(0.012, abs=1e-4)
