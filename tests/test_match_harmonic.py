"""The harmonic candidate (pipeline.match.harmonic): extremities, harmonic coordinates that
are proportional along a tube, the slide they undo, and when `fm` runs and keeps it."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pipeline.match import correspond, fm, harmonic
from pipeline.match.laplacian import normalize_vertices
from pipeline.match.metrics import SourceGeodesics, mean_geodesic_error

RINGS, AROUND = 41, 16


def _closed_tube(length: float, radius: float = 0.05):
    """A tube along z with a pole vertex closing each end: RINGS x AROUND ring vertices,
    then the bottom and the top pole. Every length has the same vertex order, so the
    true map between two of them is the identity."""
    z = np.linspace(-length / 2, length / 2, RINGS)
    a = np.linspace(0, 2 * np.pi, AROUND, endpoint=False)
    v = np.stack([np.tile(radius * np.cos(a), RINGS), np.tile(radius * np.sin(a), RINGS), np.repeat(z, AROUND)], 1)
    i, j = np.meshgrid(np.arange(RINGS - 1), np.arange(AROUND), indexing="ij")
    p, q = i * AROUND + j, i * AROUND + (j + 1) % AROUND
    side = np.concatenate([np.stack([p, q, p + AROUND], -1), np.stack([q, q + AROUND, p + AROUND], -1)]).reshape(-1, 3)
    bottom, top, last = RINGS * AROUND, RINGS * AROUND + 1, (RINGS - 1) * AROUND
    j, jn = np.arange(AROUND), (np.arange(AROUND) + 1) % AROUND
    caps = np.concatenate([np.stack([np.full(AROUND, bottom), jn, j], 1),
                           np.stack([np.full(AROUND, top), last + j, last + jn], 1)])
    v = np.vstack([v, [0, 0, -length / 2 - radius], [0, 0, length / 2 + radius]])
    return v, np.concatenate([side, caps]).astype(np.int64)


def _ring_map(power: float) -> np.ndarray:
    """A map between two such tubes that keeps both poles and each vertex's place round
    the ring but moves the fraction t of the length to t ** power: a slide, as the
    functional map makes along a limb whose length changed."""
    ring = np.r_[np.repeat(np.arange(RINGS), AROUND), -1, RINGS]  # the poles as rings -1 and RINGS
    column = np.r_[np.tile(np.arange(AROUND), RINGS), 0, 0]
    to = np.rint(((ring + 1) / (RINGS + 1)) ** power * (RINGS + 1)).astype(int) - 1
    return np.where(to < 0, RINGS * AROUND, np.where(to >= RINGS, RINGS * AROUND + 1, to * AROUND + column))


def test_the_extremities_of_a_tube_are_its_two_poles():
    v, f = _closed_tube(1.0)
    u = normalize_vertices(v, f)[0]
    x = harmonic.extremities(u, harmonic.edge_graph(u, f))
    assert sorted(x.tolist()) == [RINGS * AROUND, RINGS * AROUND + 1]


def test_harmonic_coordinates_sum_to_one_and_run_linearly_along_a_tube():
    v, f = _closed_tube(1.0)
    u = normalize_vertices(v, f)[0]
    poles = np.array([RINGS * AROUND, RINGS * AROUND + 1])
    H = harmonic.harmonic_coordinates(u, f, harmonic.edge_graph(u, f), poles)
    assert H.shape == (len(v), 2)
    np.testing.assert_allclose(H.sum(axis=1), 1.0, atol=1e-9)
    ring = np.repeat(np.arange(RINGS), AROUND)
    top = H[: RINGS * AROUND, 1]
    means = np.array([top[ring == r].mean() for r in range(RINGS)])
    assert means[20] == pytest.approx(0.5, abs=1e-6)  # the middle ring, by symmetry
    # linear in the ring's height between the patches (the poles' 0.03 caps aside)
    inner = slice(5, RINGS - 5)
    slope, offset = np.polyfit(np.arange(RINGS)[inner], means[inner], 1)
    assert np.abs(means[inner] - (slope * np.arange(RINGS)[inner] + offset)).max() < 0.01
    assert slope > 0.015  # rising from the bottom pole's 0 to the top pole's 1


def test_the_harmonic_candidate_undoes_a_slide_onto_a_longer_tube():
    """A tube 50 % longer, the map slid (both ends kept, the middle at t ** 1.5): the
    harmonic coordinates pull every ring towards its proportional place."""
    v1, f1 = _closed_tube(1.0)
    v2, f2 = _closed_tube(1.5)
    u1, u2 = normalize_vertices(v1, f1)[0], normalize_vertices(v2, f2)[0]
    p2p_21, p2p_12 = _ring_map(1.5), _ring_map(1 / 1.5)
    geodesics = SourceGeodesics(v1, f1)
    truth = np.arange(len(v1))
    before = mean_geodesic_error(geodesics, p2p_21, truth)
    t12, t21, n_landmarks = harmonic.harmonic_align(u1, f1, u2, f2, p2p_12, p2p_21)
    assert n_landmarks == 2
    assert before > 0.15
    assert mean_geodesic_error(geodesics, t21, truth) < 0.75 * before
    # the other direction as well (0.228 -> 0.177: the stay term, in the longer tube's
    # coordinates, holds it more)
    geodesics_2 = SourceGeodesics(v2, f2)
    assert mean_geodesic_error(geodesics_2, t12, truth) < 0.85 * mean_geodesic_error(geodesics_2, p2p_12, truth)


def test_fewer_than_two_paired_landmarks_give_no_candidate():
    """A map that sends both poles to one pole pairs one landmark: one harmonic function
    would be constant, so there is no candidate."""
    v1, f1 = _closed_tube(1.0)
    v2, f2 = _closed_tube(1.5)
    u1, u2 = normalize_vertices(v1, f1)[0], normalize_vertices(v2, f2)[0]
    collapsed = np.full(len(v1), RINGS * AROUND)  # everything to the bottom pole
    assert harmonic.harmonic_align(u1, f1, u2, f2, collapsed, collapsed) is None


def test_fm_runs_the_harmonic_candidate_only_between_shapes_of_other_sizes(monkeypatch):
    """A shape and itself do not try it, a longer tube does (`harmonic.applies`),
    harmonic=0 turns it off."""
    calls = []
    real = harmonic.harmonic_align
    monkeypatch.setattr(harmonic, "harmonic_align", lambda *a, **k: calls.append(1) or real(*a, **k))
    v1, f1 = _closed_tube(1.0)
    v2, f2 = _closed_tube(1.5)
    kw = dict(k=40, k_fit=20, zoomout_k=40, bcicp_k=40, zoomout_samples=400, restarts=0, shells=0)
    same = correspond(v1, f1, v1.copy(), f1, "fm", **kw)
    assert calls == [] and "refine.harmonic" not in same.timings
    longer = correspond(v1, f1, v2, f2, "fm", **kw)
    assert calls == [1] and "refine.harmonic" in longer.timings
    off = correspond(v1, f1, v2, f2, "fm", harmonic=0, **kw)
    assert calls == [1] and off.params["harmonic"] == 0 and "refine.harmonic" not in off.timings


def test_the_candidate_applies_to_other_proportions_even_at_one_area():
    """A thinner, longer tube of the same area is not the tube deformed: its spectrum
    differs (`harmonic.SPECTRAL_GATE`); the tube scaled, or itself, is."""
    from pipeline.match import compute_basis

    v1, f1 = _closed_tube(1.0)
    v2, f2 = _closed_tube(1.5, radius=0.05 / 1.5)
    b1, b2 = compute_basis(v1, f1, 30), compute_basis(v2, f2, 30)
    assert abs(np.log(b2.area / b1.area)) < 0.05  # the area gate alone would not tell
    assert harmonic.spectral_distance(b1.evals, b2.evals) > 2 * harmonic.SPECTRAL_GATE
    assert harmonic.applies(b1, f1, b2, f2)
    b3 = compute_basis(2.0 * v1, f1, 30)  # the same shape, 4x the area
    assert harmonic.spectral_distance(b1.evals, b3.evals) < 1e-6
    assert harmonic.applies(b1, f1, b3, f1)  # other sizes: the area gate
    assert not harmonic.applies(b1, f1, compute_basis(v1 + 1.0, f1, 30), f1)
    # one more handle (a torus against the tube): another topology, never
    torus = trimesh.creation.torus(major_radius=0.5, minor_radius=0.05)
    b4 = compute_basis(np.asarray(torus.vertices), np.asarray(torus.faces), 30)
    assert not harmonic.applies(b1, f1, b4, np.asarray(torus.faces))


def test_the_candidate_is_kept_only_when_it_stretches_less_by_the_margin(monkeypatch):
    """`fm._harmonic`'s rule, its steps stubbed: the candidate's maps replace the given
    ones when their energy is below the given maps' by more than harmonic.MARGIN."""
    given = (np.zeros((4, 4)), np.array([0, 1, 2]), np.array([2, 1, 0]))
    candidate = (np.ones((4, 4)), np.array([1, 1, 1]), np.array([0, 0, 0]))
    monkeypatch.setattr(harmonic, "harmonic_align", lambda *a, **k: (candidate[1], candidate[2], 3))
    monkeypatch.setattr(fm.refine, "bcicp", lambda *a, **k: candidate)
    params = {"bcicp_k": 4, "bcicp_iter": 1}

    def run(energy_of_candidate, energy_given=2.5):
        monkeypatch.setattr(fm.shells, "dirichlet_energy",
                            lambda t12, t21, *a: energy_of_candidate if t12 is candidate[1] else energy_given)
        return fm._harmonic(*given, None, None, None, None, None, None, None, params)

    assert run(2.5 - 2 * harmonic.MARGIN)[0] is candidate[0]
    assert run(2.5 - 0.5 * harmonic.MARGIN)[0] is given[0]
    assert run(2.6)[0] is given[0]
    monkeypatch.setattr(harmonic, "harmonic_align", lambda *a, **k: None)
    assert run(0.0)[0] is given[0]  # no candidate: the given maps


@pytest.mark.slow
def test_the_harmonic_candidate_improves_a_model_to_variant_pair():
    """cable -> cable-b d1 (ground truth, lead 40 % thicker, plug 25 % longer): 0.0444
    without the candidate, 0.0409 with it (the README's table)."""
    from pipeline.bench.match import run_pair
    from pipeline.bench.variants import variant_pair

    pair = variant_pair("cable-b", 1)
    geodesics = SourceGeodesics(pair.source.vertices, pair.source.faces)
    errors = {}
    for on in (0, 1):
        row = run_pair(pair.source, pair.source_template, pair.target, pair.target_template, pair.instance_0,
                       "fm", geodesics=geodesics, harmonic=on)
        errors[on] = row["mean_geodesic_error"]
        assert ("refine.harmonic" in row["timings"]) == bool(on)
    assert errors[1] < errors[0] - 0.002
