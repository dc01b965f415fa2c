"""Variants of the dataset objects (pipeline/objects/variants.py): the base's
triangulation in other proportions, valid in every deformation, resolvable by name."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from pipeline.errors import UnknownNameError
from pipeline.objects import (
    N_DEFORMATIONS,
    OBJECT_NAMES,
    VARIANT_NAMES,
    ObjectParams,
    base_object,
    load_object,
    object_info,
)
from pipeline.objects import validate as V

ALL = [(n, k) for n in VARIANT_NAMES for k in range(N_DEFORMATIONS)]
GAP = 0.005  # the base objects' part gap (scan resolution)


def test_every_object_has_two_variants_named_after_it():
    for name in OBJECT_NAMES:
        assert {f"{name}-b", f"{name}-c"} <= set(VARIANT_NAMES)
        assert base_object(name) == name
    assert all(base_object(v) == v.rsplit("-", 1)[0] for v in VARIANT_NAMES)
    assert base_object("teddy-b") == "teddy"


@pytest.mark.parametrize("name", VARIANT_NAMES)
def test_a_variant_shares_its_base_triangulation_labels_and_info(name):
    base = base_object(name)
    b0, info, binfo = load_object(base, 0), object_info(name), object_info(base)
    assert (info.part_names, info.region_part, info.density) == (binfo.part_names, binfo.region_part, binfo.density)
    assert info.name == name and info.description != binfo.description
    assert len(info.deformation_descriptions) == N_DEFORMATIONS
    for k in range(N_DEFORMATIONS):
        o = load_object(name, k)
        assert o.name == name and o.part_names == b0.part_names
        assert np.array_equal(o.mesh.faces, b0.mesh.faces) and np.array_equal(o.labels, b0.labels)
        assert not np.allclose(o.mesh.vertices, load_object(base, k).mesh.vertices, atol=1e-3)


@pytest.mark.parametrize("name,k", ALL)
def test_a_variant_deformation_is_a_valid_object(name, k):
    """Closed, one piece, no self-intersection, on the table, stable, parts apart (but
    where the base's own parts touch: the closed pliers), the region fits the gripper."""
    o = load_object(name, k)
    v, f = o.mesh.vertices, o.mesh.faces
    assert V.n_components(len(v), f) == 1 and V.signed_volume(v, f) > 0
    assert len(V.self_intersections(v, f)) == 0
    assert abs(v[:, 2].min()) < 1e-12 and v[:, 2].max() <= 0.25 and np.all(np.ptp(v[:, :2], 0) <= 0.45)
    assert V.support_margin(v, f) > 0.005
    named = [i for i in range(1, len(o.part_names))]
    gaps = [V.min_distance(v[o.labels == i], v[o.labels == j]) for i in named for j in named if i < j]
    if gaps and not (base_object(name) == "pliers" and k == 4):
        assert min(gaps) >= GAP
    assert V.min_width(v[o.part_mask(object_info(name).region_part)]) <= 0.068


def _axis_extent(points: np.ndarray, a, b) -> float:
    """Extent (m) of points (k, 3) along the direction a -> b."""
    d = np.asarray(b, float) - np.asarray(a, float)
    return float(np.ptp(points @ (d / np.linalg.norm(d))))


def _ratio(measure, name: str) -> float:
    return measure(name) / measure(base_object(name))


def test_the_proportions_differ_as_described():
    from pipeline.objects import cable, pipe, pliers, teddy

    def part(name, p, k=0):
        o = load_object(name, k)
        return o.mesh.vertices[o.part_mask(p)]

    def base_ids(name, mask_fn):
        """Vertices of `name` at the base template's vertex ids selected by mask_fn."""
        return load_object(name, 0).mesh.vertices[mask_fn(load_object(base_object(name), 0))]

    arm = lambda n: _axis_extent(part(n, "right_arm"), teddy.SHOULDER, teddy.HAND)  # noqa: E731
    leg = lambda n: _axis_extent(part(n, "right_leg"), teddy.HIP, teddy.FOOT)  # noqa: E731
    head = lambda n: float(np.ptp(part(n, "head")[:, 2]))  # noqa: E731
    # torso depth front to back at mid-height, at the base's body vertices near y = 0
    belly = lambda n: float(np.ptp(base_ids(n, lambda b: (b.labels == 0) & (np.abs(b.mesh.vertices[:, 1]) < 0.01)  # noqa: E731
                                             & (np.abs(b.mesh.vertices[:, 2] - 0.052) < 0.008))[:, 0]))
    assert _ratio(arm, "teddy-b") >= 1.25 and _ratio(head, "teddy-b") >= 1.15
    assert _ratio(leg, "teddy-c") <= 0.8 and _ratio(belly, "teddy-c") >= 1.2

    g = pliers.GAMMA0
    handle = lambda n: _axis_extent(part(n, "left_handle"), (0, 0, 0), (np.cos(np.pi - g), np.sin(np.pi - g), 0))  # noqa: E731
    jaw_ids = pliers._mesh()[0][:, 0] > 0.02
    jaw = lambda n: float(np.ptp(load_object(n, 0).mesh.vertices[jaw_ids], 0)[:2].prod())  # noqa: E731
    assert _ratio(handle, "pliers-b") >= 1.25 and _ratio(jaw, "pliers-b") == pytest.approx(1.0)
    assert _ratio(jaw, "pliers-c") >= 1.4 and _ratio(handle, "pliers-c") == pytest.approx(1.0)

    s = cable._material()[0]
    lead = lambda n: float(load_object(n, 0).mesh.vertices[(s > 0.1) & (s < 0.4), 2].max())  # noqa: E731
    plug_h = lambda n: float(part(n, "plug")[:, 2].max())  # noqa: E731

    def plug_len(n):  # extent along the plug's principal axis (its length, with the pins)
        p = part(n, "plug") - part(n, "plug").mean(0)
        return float(np.ptp(p @ np.linalg.svd(p, full_matrices=False)[2][0]))

    assert _ratio(lead, "cable-b") == pytest.approx(1.4, abs=0.01) and _ratio(plug_len, "cable-b") >= 1.15
    assert _ratio(lead, "cable-c") == pytest.approx(0.75, abs=0.01) and _ratio(plug_h, "cable-c") == pytest.approx(1.2, abs=0.01)

    wheel = lambda n: float(np.ptp(part(n, "wheel")[:, :2], 0).max())  # noqa: E731
    _, _, ps, pu, pw = pipe._material()
    rim = np.hypot(pu, pw - pipe.Z_C) > pipe.R_PIPE + 0.005

    def centre_module(n):  # distance between the centre module's two flanges
        v = load_object(n, 0).mesh.vertices
        a, b = (v[rim & (np.abs(ps - pipe.FLANGE_AT[i]) < 0.002)].mean(0) for i in (2, 3))
        return float(np.linalg.norm(a - b))

    assert _ratio(wheel, "pipe-b") == pytest.approx(1.3, abs=0.01) and _ratio(centre_module, "pipe-b") == pytest.approx(1.0)
    assert _ratio(wheel, "pipe-c") == pytest.approx(0.85, abs=0.01) and _ratio(centre_module, "pipe-c") >= 1.2


def test_variants_are_deterministic():
    """A fresh computation (no cache on the way) is byte-equal to the loaded mesh."""
    from pipeline.objects import variants

    for name in ("pliers-b", "teddy-c", "cable-b", "pipe-c"):
        for fn in (variants._pliers_rest, variants._teddy_rest):
            fn.cache_clear()
        for k in (0, 3):
            assert variants.deformed_vertices(name, k).tobytes() == load_object(name, k).mesh.vertices.tobytes()


def test_params_take_a_variant_and_refuse_unknown_names_listing_the_variants():
    p = ObjectParams(object="pliers-b", deformation=3)
    p.check()
    assert p.to_dict() == {"object": "pliers-b", "deformation": 3}
    for call in (lambda: ObjectParams(object="pliers-z").check(), lambda: load_object("teddy-z", 0),
                 lambda: object_info("spoon"), lambda: base_object("spoon")):
        with pytest.raises(UnknownNameError) as e:
            call()
        assert all(n in str(e.value) for n in (*OBJECT_NAMES, *VARIANT_NAMES))


def test_the_cli_lists_checks_and_exports_a_variant(tmp_path):
    from typer.testing import CliRunner

    from cli.main import app as cli_app

    runner = CliRunner()
    r = runner.invoke(cli_app, ["objects", "--json"])
    assert r.exit_code == 0 and {"object": "teddy-b", "variant_of": "teddy"}.items() <= next(
        d for d in json.loads(r.stdout) if d["object"] == "teddy-b").items()
    r = runner.invoke(cli_app, ["objects", "stats", "pliers-b", "--json"])
    assert r.exit_code == 0, r.output
    rows = json.loads(r.stdout)
    assert [row["object"] for row in rows] == ["pliers-b"] * 5 and all(row["self_intersections"] == 0 for row in rows)
    out = tmp_path / "teddy-b2.ply"
    assert runner.invoke(cli_app, ["objects", "export", "teddy-b", "-d", "2", "--out", str(out)]).exit_code == 0
    assert len(trimesh.load(out, process=False).vertices) == load_object("teddy-b", 2).mesh.n_vertices
    r = runner.invoke(cli_app, ["objects", "stats", "teddy-z"])
    assert r.exit_code == 2 and "teddy-b" in r.output
