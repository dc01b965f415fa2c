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


def test_fm_runs_the_landmark_candidates_only_between_shapes_of_other_sizes(monkeypatch):
    """A shape and itself do not try them, a longer tube does (`harmonic.applies`): the
    harmonic candidate, then the fraction one; harmonic=0 and fraction=0 turn each off."""
    calls = []
    for kind in harmonic.CANDIDATES:
        real = getattr(harmonic, f"{kind}_align")
        monkeypatch.setattr(harmonic, f"{kind}_align", lambda *a, _k=kind, _r=real, **k: calls.append(_k) or _r(*a, **k))
    v1, f1 = _closed_tube(1.0)
    v2, f2 = _closed_tube(1.5)
    kw = dict(k=40, k_fit=20, zoomout_k=40, bcicp_k=40, zoomout_samples=400, restarts=0, shells=0)
    same = correspond(v1, f1, v1.copy(), f1, "fm", **kw)
    assert calls == [] and "refine.harmonic" not in same.timings and "refine.fraction" not in same.timings
    longer = correspond(v1, f1, v2, f2, "fm", **kw)
    assert calls == ["harmonic", "fraction"] and {"refine.harmonic", "refine.fraction"} <= set(longer.timings)
    calls.clear()
    off = correspond(v1, f1, v2, f2, "fm", harmonic=0, **kw)
    assert calls == ["fraction"] and off.params["harmonic"] == 0 and "refine.harmonic" not in off.timings
    calls.clear()
    off = correspond(v1, f1, v2, f2, "fm", harmonic=0, fraction=0, **kw)
    assert calls == [] and off.params["fraction"] == 0 and "refine.fraction" not in off.timings
    assert correspond(v1, f1, v2, f2, "fm", refine="zoomout", **kw).params["fraction"] == 0  # BCICP's candidate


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


@pytest.mark.parametrize("kind", list(harmonic.CANDIDATES))
def test_a_landmark_candidate_is_kept_only_when_it_stretches_less_by_its_margin(monkeypatch, kind):
    """`fm._landmark_candidate`'s rule, its steps stubbed: the candidate's maps replace the
    given ones when their energy is below the given maps' by more than harmonic.MARGIN,
    and the kept maps' energy is passed on."""
    margin = harmonic.MARGIN
    given = (np.zeros((4, 4)), np.array([0, 1, 2]), np.array([2, 1, 0]))
    candidate = (np.ones((4, 4)), np.array([1, 1, 1]), np.array([0, 0, 0]))
    monkeypatch.setattr(harmonic, f"{kind}_align", lambda *a, **k: (candidate[1], candidate[2], 3))
    monkeypatch.setattr(fm.refine, "bcicp", lambda *a, **k: candidate)
    params = {"bcicp_k": 4, "bcicp_iter": 1}

    def run(energy_of_candidate, energy_given=2.5):
        monkeypatch.setattr(fm.shells, "dirichlet_energy",
                            lambda t12, t21, *a: energy_of_candidate if t12 is candidate[1] else energy_given)
        return fm._landmark_candidate(kind, *given, None, None, None, None, None, None, None, params)

    kept = run(2.5 - margin - 0.001)
    assert kept[0] is candidate[0] and kept[3] == pytest.approx(2.5 - margin - 0.001)
    assert run(2.5 - 0.5 * margin)[0] is given[0]
    assert run(2.5 - margin)[0] is given[0]  # lower by the margin exactly: not enough
    assert run(2.6)[0] is given[0] and run(2.6)[3] == 2.5
    monkeypatch.setattr(harmonic, f"{kind}_align", lambda *a, **k: None)
    assert run(0.0)[0] is given[0]  # no candidate: the given maps


def test_fraction_coordinates_run_from_each_tip_to_the_hub_in_proportion():
    """Two stars, one with a branch 50 % longer: the centre is the hub; a tip's coordinate
    is 0 at the tip and 1 at the hub; along the lengthened branch it takes the same values
    at the same fractions of the branch on both stars (within 0.03, the caps' and the
    hub's surface paths), where the raw distance from the tip differs by half the branch."""
    from pipeline.bench.synthetic import STAR_DIRECTIONS as dirs
    from pipeline.bench.synthetic import star

    found = {}
    for name, lengths in (("even", (0.6, 0.6, 0.6, 0.6)), ("long", (0.9, 0.6, 0.6, 0.6))):
        mesh = star(lengths)
        v, f = mesh.vertices, mesh.faces
        u = normalize_vertices(v, f)[0]
        graph = harmonic.edge_graph(u, f)
        agd = harmonic.average_geodesic_distance(u, graph)
        centre = int(np.argmin(agd))
        assert np.linalg.norm(v[centre, :2]) < 0.1  # the hub (the capsules' radius 0.06)
        tips = harmonic.extremities(u, graph, agd=agd)
        assert len(tips) == 4
        tips = tips[np.argsort(np.argmax(v[tips] @ dirs.T, axis=1))]  # in the branches' order
        F = harmonic.fraction_coordinates(graph, tips, centre)
        assert np.allclose(F[tips, np.arange(4)], 0.0) and np.allclose(F[centre], 1.0)
        along = v @ dirs[0]
        on_axis = np.linalg.norm(v - np.outer(along, dirs[0]), axis=1) < 0.1
        found[name] = [F[on_axis & (np.abs(along - t * lengths[0]) < 0.02), 0].mean() for t in (0.25, 0.5, 0.75)]
    assert np.all(np.diff(found["long"]) < -0.15)  # falling from the hub side to the tip side
    assert np.abs(np.subtract(found["even"], found["long"])).max() < 0.03, found


@pytest.mark.slow
@pytest.mark.parametrize("kind, variant, deformation, gain", [
    # cable -> cable-b d1 (lead 40 % thicker, plug 25 % longer): 0.0444 -> 0.0409
    ("harmonic", "cable-b", 1, 0.002),
    # pliers -> pliers-b d2 (handles 29 % longer): 0.0305 (the harmonic one alone) -> 0.0290
    ("fraction", "pliers-b", 2, 0.001),
])
def test_a_landmark_candidate_improves_a_model_to_variant_pair(kind, variant, deformation, gain):
    """Ground truth, with the candidate off and on (the README's table)."""
    from pipeline.bench.match import run_pair
    from pipeline.bench.variants import variant_pair

    pair = variant_pair(variant, deformation)
    geodesics = SourceGeodesics(pair.source.vertices, pair.source.faces)
    errors = {}
    for on in (0, 1):
        row = run_pair(pair.source, pair.source_template, pair.target, pair.target_template, pair.instance_0,
                       "fm", geodesics=geodesics, **{kind: on})
        errors[on] = row["mean_geodesic_error"]
        assert (f"refine.{kind}" in row["timings"]) == bool(on)
    assert errors[1] < errors[0] - gain
