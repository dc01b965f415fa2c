"""The procedural object dataset: geometry, labels, deformations, API (docs/architecture.md, "Dataset")."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import InvalidInputError, UnknownNameError
from pipeline.objects import (
    DATASET_VERSION,
    N_DEFORMATIONS,
    OBJECT_NAMES,
    export_object,
    load_object,
    object_info,
    part_colors,
    render_grid,
)
from pipeline.objects import validate as V

ALL = [(n, k) for n in OBJECT_NAMES for k in range(N_DEFORMATIONS)]
GAP = 0.005  # parts and distant surface regions keep this far apart (scan resolution)
REPO = Path(__file__).resolve().parents[1]


def _closed(name, k):
    return name == "pliers" and k == 4


@pytest.fixture(scope="module")
def inst():
    return {(n, k): load_object(n, k) for n, k in ALL}


def _named(obj):
    return [(i, p) for i, p in enumerate(obj.part_names) if i > 0]


# --- validate.py on known inputs ----------------------------------------------------


def test_self_intersection_checker_finds_crossing_triangles_and_passes_a_sphere():
    import trimesh

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.2, 0.2, -0.5], [0.3, 0.2, 0.5], [0.2, 0.3, 0.5]], float)
    assert V.self_intersections(v, np.array([[0, 1, 2], [3, 4, 5]])).tolist() == [[0, 1]]
    # Same triangles, the second lifted clear of the first: no crossing.
    v2 = v.copy()
    v2[3:, 2] += 1.0
    assert len(V.self_intersections(v2, np.array([[0, 1, 2], [3, 4, 5]]))) == 0
    # Two triangles sharing a vertex, one piercing the other through its far edge.
    v3 = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.6, 0.6, -0.3], [0.6, 0.6, 0.3]], float)
    assert len(V.self_intersections(v3, np.array([[0, 1, 2], [0, 3, 4]]))) == 1
    s = trimesh.creation.icosphere(4)
    assert len(V.self_intersections(s.vertices, s.faces)) == 0
    # Push a cap of the sphere through the opposite side: now it must cross.
    dented = s.vertices.copy()
    cap = dented[:, 2] > 0.8
    dented[cap, 2] -= 1.7
    assert len(V.self_intersections(dented, s.faces)) > 0


def test_rigid_residual_is_zero_for_a_rigid_motion_and_positive_for_a_bend():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(200, 3))
    rot = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    rot *= np.sign(np.linalg.det(rot))
    assert V.rigid_residual(a, a @ rot.T + 0.3) < 1e-12
    bent = a.copy()
    bent[a[:, 0] > 0, 1] += a[a[:, 0] > 0, 0]
    assert V.rigid_residual(a, bent) > 0.1


# --- geometry of all 20 meshes ------------------------------------------------------


def test_deformations_share_the_template_triangulation(inst):
    for name in OBJECT_NAMES:
        f0 = inst[name, 0].mesh.faces
        n0 = inst[name, 0].mesh.n_vertices
        for k in range(1, N_DEFORMATIONS):
            assert inst[name, k].mesh.n_vertices == n0
            assert np.array_equal(inst[name, k].mesh.faces, f0)
            assert np.array_equal(inst[name, k].labels, inst[name, 0].labels)


@pytest.mark.parametrize("name,k", ALL)
def test_mesh_is_closed_oriented_clean_and_well_shaped(inst, name, k):
    m = inst[name, k].mesh
    rep = V.edge_manifold_report(m.faces)
    assert rep["watertight"] and rep["winding_consistent"]
    assert V.n_components(m.n_vertices, m.faces) == 1
    assert V.signed_volume(m.vertices, m.faces) > 0
    assert len(V.self_intersections(m.vertices, m.faces)) == 0
    assert 2000 <= m.n_vertices <= 6000
    ang = np.degrees(V.triangle_angles(m.vertices, m.faces)).min(1)
    assert ang.min() > 5.0 and np.percentile(ang, 1) > 15.0


@pytest.mark.parametrize("name,k", ALL)
def test_mesh_fits_the_workspace_and_rests_stably(inst, name, k):
    v = inst[name, k].mesh.vertices
    lo, hi = v.min(0), v.max(0)
    assert abs(lo[2]) < 1e-12 and hi[2] <= 0.25
    assert np.all(hi[:2] - lo[:2] <= 0.45)
    assert np.allclose((lo[:2] + hi[:2]) / 2, 0, atol=1e-9)
    # Centre of mass projects inside the contact polygon, at least 10 mm in.
    assert V.support_margin(v, inst[name, k].mesh.faces) > 0.010


@pytest.mark.parametrize("name,k", ALL)
def test_parts_are_connected_graspable_and_apart(inst, name, k):
    obj = inst[name, k]
    v, f = obj.mesh.vertices, obj.mesh.faces
    adj = V.vertex_adjacency(len(v), f)
    from scipy.sparse import csgraph

    for i, part in _named(obj):
        idx = np.flatnonzero(obj.labels == i)
        assert len(idx) >= 50, part
        n_comp = csgraph.connected_components(adj[idx][:, idx], directed=False)[0]
        assert n_comp == 1, part
        assert V.min_width(v[idx]) <= 0.055, part
    gaps = [
        V.min_distance(v[obj.labels == i], v[obj.labels == j])
        for i, _ in _named(obj)
        for j, _ in _named(obj)
        if i < j
    ]
    if _closed(name, k):
        assert 0.0 < min(gaps) < GAP  # the closed pliers' handles nearly touch
    elif gaps:
        assert min(gaps) >= GAP
    near = V.near_contacts(v, f, eps=GAP, geodesic_min=0.02)
    if _closed(name, k):
        assert len(near) > 0
    else:
        assert len(near) == 0


def test_named_parts_cover_sensible_regions(inst):
    cable = inst["cable", 0]
    plug = cable.mesh.vertices[cable.part_mask("plug")]
    assert 0.03 < np.ptp(plug, 0).max() < 0.07  # the plug body, not a stretch of cable
    teddy = inst["teddy", 0]
    v = teddy.mesh.vertices
    # The bear faces -x: its own right arm is on +y, left on -y; the head on top.
    assert v[teddy.part_mask("right_arm"), 1].min() > 0 > v[teddy.part_mask("left_arm"), 1].max()
    assert v[teddy.part_mask("head"), 2].min() > 0.5 * v[:, 2].max()
    pl = inst["pliers", 0]
    assert pl.mesh.vertices[pl.part_mask("left_handle"), 1].min() > 0
    assert pl.mesh.vertices[pl.part_mask("right_handle"), 1].max() < 0
    pipe = inst["pipe", 0]
    assert pipe.mesh.vertices[pipe.part_mask("wheel"), 2].min() > 0.6 * pipe.mesh.vertices[:, 2].max()


def _farthest_miss(points: np.ndarray, reference: np.ndarray) -> float:
    """Largest distance (m) from a point of `points` to its nearest `reference` point."""
    from scipy.spatial import cKDTree

    return float(cKDTree(reference).query(points)[0].max())


def test_no_half_turn_maps_an_end_module_or_a_jaw_onto_itself():
    """The near-symmetries matching fell into (DATASET_VERSION 1), measured in each
    object's own straightened frame (arclength s, lateral u, height w): a half turn of
    the cable's plug or connector about the cable axis, of a pipe module about its axis,
    the pipe reversed end to end, the pliers' jaws swapped by the mirror y -> -y. Each
    must leave material a scan resolves (>= 6 mm; the jaw notch 2.5 mm at 2.6 mm
    vertex spacing) away from the surface."""
    from pipeline.objects import cable, pipe, pliers

    s, u, w, _ = cable._material()
    axis_w = cable.CABLE_H / 2
    for part in (s >= cable.S_SHOULDER, s <= cable.S_CONN):
        p = np.column_stack([s[part], u[part], w[part]])
        turned = p * [1, -1, -1] + [0, 0, 2 * axis_w]
        assert _farthest_miss(turned, p) > 0.006
    plug = np.column_stack([s, u, w])[s >= cable.S_SHOULDER]
    assert _farthest_miss(plug * [1, -1, 1], plug) > 0.006  # no mirror image either

    _, _, s, u, w = pipe._material()
    p = np.column_stack([s, u, w])
    assert _farthest_miss(p * [-1, -1, 1] + [pipe.S_END, 0, 0], p) > 0.02
    for module in (s < pipe.S_J1, s > pipe.S_S3):
        m = p[module]
        assert _farthest_miss(m * [1, -1, -1] + [0, 0, 2 * pipe.Z_C], m) > 0.02

    v, _, _ = pliers._mesh()
    jaws = v[:, 0] > 0.02
    jaw_a, jaw_b = v[jaws & (v[:, 1] < 0)], v[jaws & (v[:, 1] > 0)]
    assert min(_farthest_miss(jaw_b * [1, -1, 1], jaw_a), _farthest_miss(jaw_a * [1, -1, 1], jaw_b)) > 0.0025


def test_deformations_are_large_and_non_rigid(inst):
    for name in OBJECT_NAMES:
        v0 = inst[name, 0].mesh.vertices
        diag = inst[name, 0].mesh.bbox_diagonal
        for k in range(1, N_DEFORMATIONS):
            frac = V.rigid_residual(v0, inst[name, k].mesh.vertices) / diag
            assert frac >= 0.05, (name, k, frac)


# --- API ----------------------------------------------------------------------------


def test_object_info_matches_the_meshes(inst):
    regions = {"cable": "plug", "teddy": "right_arm", "pipe": "wheel", "pliers": "left_handle"}
    for name in OBJECT_NAMES:
        info = object_info(name)
        assert info.region_part == regions[name]
        assert info.region_part in info.part_names and "body" not in info.part_names
        assert info.n_vertices == inst[name, 0].mesh.n_vertices
        assert info.n_faces == len(inst[name, 0].mesh.faces)
        assert len(info.deformation_descriptions) == N_DEFORMATIONS
    assert {"right_arm", "left_arm", "head"} <= set(object_info("teddy").part_names)
    assert {"left_handle", "right_handle"} <= set(object_info("pliers").part_names)
    assert isinstance(DATASET_VERSION, int)


def test_bad_names_and_indices_are_refused_with_actionable_messages():
    with pytest.raises(UnknownNameError) as e:
        load_object("teapot", 0)
    assert all(n in str(e.value) for n in OBJECT_NAMES)
    with pytest.raises(UnknownNameError):
        object_info("teapot")
    for bad in (-1, N_DEFORMATIONS, 1.5, "2"):
        with pytest.raises(InvalidInputError) as e:
            load_object("cable", bad)
        assert f"0..{N_DEFORMATIONS - 1}" in str(e.value)


def test_load_object_is_cached_and_immutable():
    a = load_object("pliers", 2)
    assert load_object("pliers", 2) is a
    with pytest.raises(ValueError):
        a.mesh.vertices[0, 0] = 1.0


_HASH_SCRIPT = """
import hashlib, json
from pipeline.objects import load_object, OBJECT_NAMES, N_DEFORMATIONS
out = {}
for n in OBJECT_NAMES:
    for k in range(N_DEFORMATIONS):
        o = load_object(n, k)
        h = hashlib.sha256()
        for a in (o.mesh.vertices, o.mesh.faces, o.labels):
            h.update(a.tobytes())
        out[f"{n}/{k}"] = h.hexdigest()
print(json.dumps(out))
"""


def test_generation_is_identical_across_processes(inst):
    here = {}
    for (n, k), o in inst.items():
        h = hashlib.sha256()
        for a in (o.mesh.vertices, o.mesh.faces, o.labels):
            h.update(a.tobytes())
        here[f"{n}/{k}"] = h.hexdigest()
    env = {"PYTHONPATH": str(REPO), "PYTHONHASHSEED": "123", "PATH": "/usr/bin:/bin"}
    # the BLAS kernel is the machine's, not the process's: a machine that pins OpenBLAS's kernel
    # (OPENBLAS_CORETYPE=Haswell on an AMD EPYC) rounds otherwise than the kernel OpenBLAS
    # would pick there, and the meshes differ in the last bits
    env.update({k: v for k, v in os.environ.items() if k.startswith(("OPENBLAS_", "MKL_", "OMP_"))})
    res = subprocess.run(
        [sys.executable, "-c", _HASH_SCRIPT], capture_output=True, text=True, env=env, cwd=REPO, timeout=120
    )
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout) == here


def test_export_round_trips_through_trimesh(tmp_path, inst):
    import trimesh

    obj = inst["teddy", 1]
    for suffix in (".obj", ".ply"):
        path = tmp_path / f"teddy1{suffix}"
        export_object(obj, path)
        back = trimesh.load(path, process=False)
        assert np.allclose(back.vertices, obj.mesh.vertices, atol=1e-6)
        assert np.array_equal(back.faces, obj.mesh.faces)
    colours = np.asarray(trimesh.load(tmp_path / "teddy1.ply", process=False).visual.vertex_colors)[:, :3]
    expected = part_colors(obj.part_names)[obj.labels]
    assert np.array_equal(colours, expected)
    with pytest.raises(InvalidInputError):
        export_object(obj, tmp_path / "teddy.stl")


def test_part_colors_are_distinct_within_each_object():
    for name in OBJECT_NAMES:
        names = ("body", *object_info(name).part_names)
        c = part_colors(names)
        assert c.shape == (len(names), 3) and c.dtype == np.uint8
        assert len({tuple(x) for x in c}) == len(names)


def test_render_grid_writes_a_png_of_the_requested_size(tmp_path):
    import matplotlib.image as mpimg

    path = tmp_path / "grid.png"
    render_grid(path, size_px=(500, 400))
    img = mpimg.imread(path)
    assert img.shape[:2] == (400, 500)
    # Not blank: coloured part pixels are present (red plug/arm/wheel/handle).
    rgb = img[..., :3]
    assert ((rgb[..., 0] > 0.6) & (rgb[..., 1] < 0.4)).sum() > 100
