"""Off the isometric path (pipeline.match.shells): the Dirichlet energy that chooses a map,
and the shell alignment that un-slides a map between shapes of other proportions."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from pipeline.bench import synthetic as S
from pipeline.errors import InvalidInputError
from pipeline.match import compute_basis, correspond
from pipeline.match.metrics import SourceGeodesics, mean_geodesic_error
from pipeline.match.shells import dirichlet_energy
from pipeline.remesh import remesh
from pipeline.types import Mesh

N = 1000


def _tube(length: float, rings: int = 41, around: int = 16):
    """An open tube along z, centred, its rings evenly spaced: (vertices, faces)."""
    z = np.linspace(-length / 2, length / 2, rings)
    a = np.linspace(0, 2 * np.pi, around, endpoint=False)
    v = np.stack([np.tile(0.05 * np.cos(a), rings), np.tile(0.05 * np.sin(a), rings), np.repeat(z, around)], axis=1)
    i, j = np.meshgrid(np.arange(rings - 1), np.arange(around), indexing="ij")
    p, q = i * around + j, i * around + (j + 1) % around
    faces = np.concatenate([np.stack([p, q, p + around], -1), np.stack([q, q + around, p + around], -1)]).reshape(-1, 3)
    return v, faces.astype(np.int64)


def test_dirichlet_energy_of_the_identity_is_two_and_prefers_a_proportional_map_to_a_slide():
    v1, f1 = _tube(1.0)
    v2, f2 = _tube(1.4)  # 40 % longer, the ends matched either way
    assert dirichlet_energy(np.arange(len(v1)), np.arange(len(v1)), v1, f1, v1, f1) == pytest.approx(2.0)
    tree_1, tree_2 = cKDTree(v1), cKDTree(v2)

    def along(points, z):
        out = points.copy()
        out[:, 2] = z
        return out

    # from the bottom ends (s = distance from them): proportional, s2 = 1.4 s1; a slide,
    # isometric for s < 0.6 and the rest of the length squeezed into the last 0.4
    s1, s2 = v1[:, 2] + 0.5, v2[:, 2] + 0.7
    prop_12 = tree_2.query(along(v1, 1.4 * s1 - 0.7))[1]
    prop_21 = tree_1.query(along(v2, s2 / 1.4 - 0.5))[1]
    slide_12 = tree_2.query(along(v1, np.where(s1 < 0.6, s1, 0.6 + 2.0 * (s1 - 0.6)) - 0.7))[1]
    slide_21 = tree_1.query(along(v2, np.where(s2 < 0.6, s2, 0.6 + 0.5 * (s2 - 0.6)) - 0.5))[1]
    e_prop = dirichlet_energy(prop_12, prop_21, v1, f1, v2, f2)
    e_slide = dirichlet_energy(slide_12, slide_21, v1, f1, v2, f2)
    assert e_prop < e_slide


def test_dirichlet_energy_caps_torn_edges():
    """A few vertices torn to the far end cost no more than the edges' capped lengths:
    the identity with 5 torn vertices stays near 2 (2.18), where the plain sum is 16.6."""
    v, f = _tube(1.0)
    torn = np.arange(len(v))
    far = np.flatnonzero(v[:, 2] > 0.45)[0]
    torn[[200, 201, 202, 203, 204]] = far  # vertices of the lower half sent to the top ring
    capped = dirichlet_energy(torn, torn, v, f, v, f)
    e = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    plain = 2 * np.square(v[torn[e[:, 0]]] - v[torn[e[:, 1]]]).sum() / np.square(v[e[:, 0]] - v[e[:, 1]]).sum()
    assert plain > 8.0 and capped < 2.3


def _stretch_arms(mesh: Mesh, factor: float) -> Mesh:
    v = mesh.vertices.copy()
    a = np.abs(v[:, 1])
    v[:, 1] = np.sign(v[:, 1]) * np.where(a > S._SHOULDER, S._SHOULDER + factor * (a - S._SHOULDER), a)
    return Mesh(v, mesh.faces)


@pytest.mark.slow
def test_shells_unslide_the_map_onto_a_figure_with_longer_arms():
    """Arms 50 % longer and posed: the functional map slides along them (error ~0.07);
    the shell-aligned candidate, chosen by its energy, takes that to ~0.03."""
    mesh, _ = S.symmetric_figure(edge=0.05)
    src, t1 = remesh(mesh, N, seed=0)
    tgt, t2 = remesh(S.pose_figure(_stretch_arms(mesh, 1.5), *S.FIGURE_POSES[1]), N, seed=5)
    truth_21 = cKDTree(mesh.vertices[t1]).query(mesh.vertices[t2])[1]
    b1, b2 = compute_basis(src.vertices, src.faces), compute_basis(tgt.vertices, tgt.faces)
    geo = SourceGeodesics(src.vertices, src.faces)
    # the energy compares maps in one scale: each shape at unit area, as fm does
    u1, u2 = src.vertices / np.sqrt(b1.area), tgt.vertices / np.sqrt(b2.area)
    errors, energies = {}, {}
    for shells in (0, 1):
        # restarts off: they repair this slide too (0.07 -> 0.03), which is not what this
        # tests; so does the fraction candidate in part (0.07 -> 0.052)
        r = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm", basis_1=b1, basis_2=b2,
                       shells=shells, restarts=0, fraction=0)
        errors[shells] = mean_geodesic_error(geo, r.p2p_21, truth_21)
        energies[shells] = dirichlet_energy(r.p2p_12, r.p2p_21, u1, src.faces, u2, tgt.faces)
        assert r.params["shells"] == shells
        assert ("refine.shells" in r.timings) == bool(shells)
    assert errors[0] > 0.05  # the slide this is about
    assert errors[1] < 0.5 * errors[0]
    assert energies[1] < energies[0]  # the kept map is the one that stretches less
    # the restarts alone (another fit size, the least-stretched map kept) also undo it
    r = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm", basis_1=b1, basis_2=b2, shells=0)
    assert mean_geodesic_error(geo, r.p2p_21, truth_21) < 0.5 * errors[0]


@pytest.mark.parametrize("option", ["shells", "harmonic", "fraction"])
def test_candidate_options_are_validated(option):
    """The switches of BCICP's candidates (the shells, the harmonic and fraction ones): 0 or 1, on by default."""
    m = trimesh.creation.icosphere(subdivisions=2)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    with pytest.raises(InvalidInputError, match=option):
        correspond(v, f, v, f, "fm", **{option: 2})
    from pipeline.match import resolve_params

    assert resolve_params("fm", {})[option] == 1
    assert resolve_params("fm", {"refine": "zoomout"})[option] == 0  # only BCICP has the candidates


def test_a_near_isometric_pair_skips_the_shell_candidate(monkeypatch):
    """Below `shells.GATE` the BCICP map is kept without aligning shells (the candidate
    changed no dataset pair's error by more than 0.0001 and doubled the time); a pair
    whose BCICP map stretches more runs it."""
    from pipeline.match import shells as shells_module

    mesh, _ = S.symmetric_figure(edge=0.05)
    src, _ = remesh(mesh, N, seed=0)
    tgt, _ = remesh(S.pose_figure(mesh, *S.FIGURE_POSES[1]), N, seed=5)
    calls = []
    real = shells_module.shell_align
    monkeypatch.setattr(shells_module, "shell_align", lambda *a, **k: calls.append(k["smoothness"]) or real(*a, **k))
    b1, b2 = compute_basis(src.vertices, src.faces), compute_basis(tgt.vertices, tgt.faces)
    gated = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm", basis_1=b1, basis_2=b2)
    assert calls == []
    monkeypatch.setattr(shells_module, "GATE", 0.0)
    forced = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm", basis_1=b1, basis_2=b2)
    # one candidate, the smooth displacement: a posed copy keeps its area, so no rigid one
    assert calls == [shells_module.SMOOTHNESS]
    assert np.mean(gated.p2p_21 == forced.p2p_21) > 0.95  # what the gate skipped would have changed little


def test_above_the_gate_the_least_stretched_of_bcicp_and_every_shell_candidate_is_kept(monkeypatch):
    """Past `shells.GATE`, between shapes of one topology whose areas differ by more than
    `shells.RIGID_AREA_GATE`: two shell candidates (the smooth displacement and the rigid
    fit alone), each BCICP-refined, and of those maps and BCICP's own the one of least
    Dirichlet energy is the result (the restarts and the harmonic candidate, which count
    among BCICP's runs, off)."""
    from pipeline.match import refine
    from pipeline.match import shells as shells_module

    mesh, _ = S.symmetric_figure(edge=0.05)
    src, _ = remesh(mesh, N, seed=0)
    tgt, _ = remesh(S.pose_figure(_stretch_arms(mesh, 1.3), *S.FIGURE_POSES[1]), N, seed=5)
    b1, b2 = compute_basis(src.vertices, src.faces), compute_basis(tgt.vertices, tgt.faces)
    assert abs(np.log(b2.area / b1.area)) > shells_module.RIGID_AREA_GATE  # longer arms, more area
    u1, u2 = (src.vertices - b1.centre) / np.sqrt(b1.area), (tgt.vertices - b2.centre) / np.sqrt(b2.area)
    maps, smoothness = [], []  # every BCICP result in call order: the main map, then the candidates'
    real_bcicp, real_align = refine.bcicp, shells_module.shell_align
    monkeypatch.setattr(refine, "bcicp", lambda *a, **k: maps.append(real_bcicp(*a, **k)) or maps[-1])
    monkeypatch.setattr(shells_module, "shell_align",
                        lambda *a, **k: smoothness.append(k["smoothness"]) or real_align(*a, **k))
    monkeypatch.setattr(shells_module, "GATE", 0.0)
    only_shells = {"restarts": 0, "harmonic": 0, "fraction": 0}
    r = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm", basis_1=b1, basis_2=b2, **only_shells)
    assert smoothness == [shells_module.SMOOTHNESS, shells_module.RIGID_SMOOTHNESS] and len(maps) == 3
    energies = [dirichlet_energy(m[1], m[2], u1, src.faces, u2, tgt.faces) for m in maps]
    best = maps[int(np.argmin(energies))]
    assert np.array_equal(r.p2p_12, best[1]) and np.array_equal(r.p2p_21, best[2])
    assert np.mean(maps[1][2] != maps[2][2]) > 0.01  # the rigid fit gives another map
    # the smooth candidate alone where the topologies differ (a scan that fused two
    # parts) or where the areas differ less than the gate (a deformed copy)
    chi = iter([2, -2])  # the source's, then the target's
    monkeypatch.setattr(shells_module, "euler_characteristic", lambda n, faces: next(chi))
    smoothness.clear()
    correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm", basis_1=b1, basis_2=b2, **only_shells)
    assert smoothness == [shells_module.SMOOTHNESS]
    monkeypatch.setattr(shells_module, "euler_characteristic", lambda n, faces: 2)
    monkeypatch.setattr(shells_module, "RIGID_AREA_GATE", 1.0)
    smoothness.clear()
    correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm", basis_1=b1, basis_2=b2, **only_shells)
    assert smoothness == [shells_module.SMOOTHNESS]


def test_a_map_above_the_restart_gate_is_recomputed_from_other_fit_sizes_and_the_least_stretched_kept(monkeypatch,
                                                                                                     caplog):
    """restarts=1: above `fm.RESTART_GATE` the method starts again at each k_fit of
    RESTART_K_FIT, and (restart_other=1) from the other descriptor (HKS) at k_fit and at
    each of those, and keeps the map of least Dirichlet energy; below it, one start. The
    restarts say so at INFO level (what `fmgrasp correspond` shows while it runs), once."""
    from pipeline.match import descriptors, fm

    mesh, _ = S.symmetric_figure(edge=0.05)
    src, _ = remesh(mesh, N, seed=0)
    tgt, _ = remesh(S.pose_figure(mesh, *S.FIGURE_POSES[1]), N, seed=5)
    b1, b2 = compute_basis(src.vertices, src.faces), compute_basis(tgt.vertices, tgt.faces)
    u1, u2 = (src.vertices - b1.centre) / np.sqrt(b1.area), (tgt.vertices - b2.centre) / np.sqrt(b2.area)
    hks_1 = descriptors.hks(b1, fm.DEFAULTS["n_descr"], fm.DEFAULTS["k"])
    starts = []  # (k_fit, descriptor of shape 1, the start's result)
    real = fm._start

    def spy(k_fit, *a, **kw):
        name = "hks" if np.array_equal(a[6], hks_1) else "wks"
        starts.append((k_fit, name, real(k_fit, *a, **kw)))
        return starts[-1][2]

    monkeypatch.setattr(fm, "_start", spy)

    def run(**kw):
        starts.clear()
        return correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm", basis_1=b1, basis_2=b2, **kw)

    caplog.set_level(logging.INFO, logger="pipeline.match")
    run()
    assert [(k, d) for k, d, _ in starts] == [(30, "wks")]  # a near-isometry: no restart
    assert "more starts" not in caplog.text
    monkeypatch.setattr(fm, "RESTART_GATE", 0.0)
    caplog.clear()
    r = run()
    sizes = list(fm.RESTART_K_FIT)
    infos = [rec.getMessage() for rec in caplog.records if rec.levelno == logging.INFO]
    assert sum("more starts" in m for m in infos) == 1, infos
    assert f"{2 * len(sizes) + 1} more starts" in " ".join(infos) and any("restarts done" in m for m in infos)
    assert [(k, d) for k, d, _ in starts] == [(30, "wks"), *((k, "wks") for k in sizes),
                                              (30, "hks"), *((k, "hks") for k in sizes)]
    energies = [dirichlet_energy(m[1], m[2], u1, src.faces, u2, tgt.faces) for _, _, m in starts]
    best = starts[int(np.argmin(energies))][2]
    assert np.array_equal(r.p2p_21, best[2]) and np.array_equal(r.p2p_12, best[1])
    assert len({round(e, 9) for e in energies}) > 1  # the starts gave different maps to choose from
    assert "restarts" in r.timings and r.params["restart_other"] == 1
    run(restart_other=0)
    assert [(k, d) for k, d, _ in starts] == [(30, "wks"), *((k, "wks") for k in sizes)]
    r = run(restarts=0)
    assert [k for k, _, _ in starts] == [30] and r.params["restart_other"] == 0
    with pytest.raises(InvalidInputError, match="restarts"):
        run(restarts=2)
    with pytest.raises(InvalidInputError, match="restart_other"):
        run(restart_other=2)


def test_bcicp_smooth_reaches_every_bcicp_run_and_is_validated(monkeypatch):
    """`bcicp_smooth` (BCICP's opening functional-space rounds) goes to the BCICP of the
    first start, of the shell candidates and of the restarts; 0 is allowed, -1 refused."""
    from pipeline.match import fm, refine
    from pipeline.match import shells as shells_module

    mesh, _ = S.symmetric_figure(edge=0.05)
    src, _ = remesh(mesh, N, seed=0)
    tgt, _ = remesh(S.pose_figure(mesh, *S.FIGURE_POSES[1]), N, seed=5)
    b1, b2 = compute_basis(src.vertices, src.faces), compute_basis(tgt.vertices, tgt.faces)
    seen = []
    real = refine.bcicp
    monkeypatch.setattr(refine, "bcicp", lambda *a, **k: seen.append(k["n_smooth"]) or real(*a, **k))
    monkeypatch.setattr(shells_module, "GATE", 0.0)  # the shell candidate runs
    monkeypatch.setattr(fm, "RESTART_GATE", 0.0)  # and so do the restarts
    small = {"k": 40, "zoomout_k": 40, "bcicp_k": 40}  # plumbing, not scores: small bases do
    r = correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm", basis_1=b1, basis_2=b2, bcicp_smooth=0,
                   **small)
    per_start = 2  # its own BCICP and the (smooth) shell candidate's: a posed copy, no rigid one
    sizes = [k for k in fm.RESTART_K_FIT if k <= small["k"]]  # a restart needs its size's eigenpairs
    n_starts = 1 + len(sizes) + (1 + len(sizes))  # and the other descriptor's
    assert seen == [0] * per_start * n_starts and r.params["bcicp_smooth"] == 0
    seen.clear()
    correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm", basis_1=b1, basis_2=b2, restarts=0, **small)
    assert seen == [fm.DEFAULTS["bcicp_smooth"]] * per_start
    with pytest.raises(InvalidInputError, match="bcicp_smooth"):
        correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm", basis_1=b1, basis_2=b2, bcicp_smooth=-1)


def test_threads_run_the_bases_restarts_and_shell_candidates_at_once_and_change_no_map(monkeypatch):
    """threads=2: the two bases, the restarts and the shell candidates run in two threads
    at once, and the maps, C_12 and parameters are those of one thread, to the bit."""
    import threading

    from pipeline.match import fm
    from pipeline.match import shells as shells_module

    mesh, _ = S.symmetric_figure(edge=0.05)
    src, _ = remesh(mesh, 600, seed=0)  # small, and small bases below: the test compares, it does not score
    tgt, _ = remesh(S.pose_figure(mesh, *S.FIGURE_POSES[1]), 600, seed=5)
    monkeypatch.setattr(fm, "RESTART_GATE", 0.0)  # every restart runs
    monkeypatch.setattr(shells_module, "GATE", 0.0)  # and both shell candidates in each start
    monkeypatch.setattr(shells_module, "candidates",
                        lambda *a: (shells_module.SMOOTHNESS, shells_module.RIGID_SMOOTHNESS))
    seen = {}  # function -> thread idents it ran in
    for module, name in ((fm, "compute_basis"), (fm, "_start"), (shells_module, "shell_align")):
        real = getattr(module, name)

        def spy(*a, _real=real, _name=name, **k):
            seen.setdefault(_name, set()).add(threading.get_ident())
            return _real(*a, **k)

        monkeypatch.setattr(module, name, spy)

    def run(threads):
        seen.clear()
        # restart_other=0: three starts, enough to run side by side, at half the cost
        return correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm", threads=threads, restart_other=0,
                          k=40, zoomout_k=40, bcicp_k=40)

    one = run(1)
    assert {name: len(idents) for name, idents in seen.items()} == {"compute_basis": 1, "_start": 1, "shell_align": 1}
    two = run(2)
    assert all(len(seen[name]) >= 2 for name in ("compute_basis", "_start", "shell_align")), seen
    assert np.array_equal(one.p2p_12, two.p2p_12) and np.array_equal(one.p2p_21, two.p2p_21)
    assert np.array_equal(one.C_12, two.C_12) and one.params == two.params
    assert "threads" not in two.params  # not a parameter: the maps do not depend on it
    for bad in (0, -1, True, 1.5):
        with pytest.raises(InvalidInputError, match="threads"):
            correspond(src.vertices, src.faces, tgt.vertices, tgt.faces, "fm", threads=bad)


def test_an_error_in_one_threaded_item_stops_the_waiting_ones():
    """`fm._each` in threads: the error reaches the caller, in the items' order, and items
    still waiting do not start (a Ctrl-C or a failed restart does not run the rest)."""
    import threading
    import time

    from pipeline.match import fm

    started, lock = [], threading.Lock()

    def fn(i):
        with lock:
            started.append(i)
        if i == 0:
            time.sleep(0.05)
            raise RuntimeError("start 0 failed")
        time.sleep(0.5)
        return i

    with pytest.raises(RuntimeError, match="start 0 failed"):
        fm._each(fn, list(range(8)), 2)
    assert 0 in started and len(started) <= 4, started
    assert list(fm._each(lambda i: i * i, [3, 1, 2], 2)) == [9, 1, 4]  # results in the items' order
