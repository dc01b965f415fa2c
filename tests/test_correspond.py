"""`fmgrasp correspond A B`: maps between the user's files in their vertex order, every
repair said, bad files refused with exit 2."""

from __future__ import annotations

import json
import re
import warnings

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from cli.main import app
from pipeline import objects
from pipeline.errors import InvalidInputError
from pipeline.match.files import correspond_files, prepare_for_match, read_truth, truth_error
from pipeline.meshio import write_mesh

runner = CliRunner()


def _flat(text: str) -> str:
    return " ".join(re.sub("[│╭╮╰╯─]", " ", text).split())


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """The pliers' model as A (.off) and deformation 2 as B (.obj) in a shuffled vertex
    order, with the true map of B's vertices onto A's (1-based, as TOSCA writes it)."""
    d = tmp_path_factory.mktemp("pair")
    a, b = objects.load_object("pliers", 0).mesh, objects.load_object("pliers", 2).mesh
    perm = np.random.default_rng(0).permutation(b.n_vertices)  # B's vertex j is template vertex perm[j]
    write_mesh(d / "A.off", a.vertices, a.faces)
    write_mesh(d / "B.obj", b.vertices[perm], np.argsort(perm)[b.faces])
    np.savetxt(d / "truth.txt", perm + 1, fmt="%d")
    return d, perm


def test_the_maps_are_in_the_files_vertex_order_and_scored_by_the_truth(pair, tmp_path):
    d, perm = pair
    out = runner.invoke(app, ["correspond", str(d / "A.off"), str(d / "B.obj"), "--out", str(tmp_path / "m.npz"),
                              "--refine", "zoomout", "--truth", str(d / "truth.txt"), "--one-based", "--json"])
    assert out.exit_code == 0, out.output
    doc = json.loads(out.stdout)
    assert doc["mean_geodesic_error"] < 0.01
    z = np.load(tmp_path / "m.npz")
    assert z["p2p_21"].shape == (len(perm),) and z["p2p_12"].shape == (len(perm),)
    assert (z["p2p_21"] == perm).mean() > 0.95  # B's vertex j is A's vertex perm[j]
    assert z["C_12"].shape == (100, 100)
    assert json.loads(str(z["params"]))["refine"] == "zoomout"


def test_the_repairs_are_said_as_they_are_made_and_json_carries_the_step_times(pair, tmp_path):
    """Human mode: a start line and each repair on stderr before the matcher's result line
    (a long pair says what it is doing while it runs); --json: the steps' seconds."""
    d, _ = pair
    b = objects.load_object("pliers", 2).mesh
    write_mesh(tmp_path / "inward.ply", b.vertices, b.faces[:, ::-1])
    args = ["correspond", str(d / "A.off"), str(tmp_path / "inward.ply"), "--out", str(tmp_path / "m.npz"),
            "--method", "icp"]
    out = runner.invoke(app, args)
    assert out.exit_code == 0, out.output
    lines = out.stderr.splitlines()
    assert lines[0].startswith("matching A.off -> inward.ply (icp)"), lines
    assert any(line.strip().startswith("B: faces wound inward") for line in lines), lines
    assert "wound inward" not in out.stdout  # said once, as it happened, not again with the result
    assert out.stdout.strip().startswith("icp: A.off")
    doc = json.loads(runner.invoke(app, [*args, "--json"]).stdout)
    assert doc["timings"]["total"] > 0 and doc["notes"]["B"] and doc["notes"]["B"][0].startswith("faces wound")


def test_a_wrong_truth_gives_a_large_error(pair):
    d, perm = pair
    result = correspond_files(d / "A.off", d / "B.obj", "icp")
    truth = read_truth(d / "truth.txt", len(perm), len(perm), one_based=True)
    shuffled = np.random.default_rng(1).permutation(truth)
    assert truth_error(result, shuffled) > 5 * truth_error(result, truth)


def test_duplicated_vertices_debris_and_inward_winding_are_repaired_and_lifted():
    s = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    V, F = np.asarray(s.vertices) * [1.5, 1.0, 0.8], np.asarray(s.faces)
    n = len(V)
    # three vertices per face (as STL), inward, plus a tiny piece far away
    V_soup, F_soup = V[F.reshape(-1)], np.arange(3 * len(F)).reshape(-1, 3)[:, ::-1]
    tiny = trimesh.creation.box(extents=(0.002,) * 3)
    V_all = np.vstack([V_soup, np.asarray(tiny.vertices) + [0.3, 0, 0]])
    F_all = np.vstack([F_soup, np.asarray(tiny.faces) + len(V_soup)])
    shape = prepare_for_match(V_all, F_all, "soup")
    text = " | ".join(shape.notes)
    for expected in ("merged", "small piece", "outward"):
        assert expected in text, text
    assert "dropped 1 small piece (" in text and f", {len(tiny.vertices)} vertices)" in text, text
    assert "unreferenced" not in text, text  # the piece's vertices are its note's, not another one
    assert len(shape.vertices) == n
    assert shape.from_file.shape == (len(V_all),)
    # every copy of a vertex maps to the same matched vertex, at the same place
    np.testing.assert_allclose(shape.vertices[shape.from_file[: len(V_soup)]], V_soup)
    # the debris' vertices take their nearest matched vertex
    assert (shape.from_file[len(V_soup):] >= 0).all()


def test_non_manifold_edges_are_kept_with_a_note():
    b1, b2 = trimesh.creation.box(extents=(0.05, 0.04, 0.03)), trimesh.creation.box(extents=(0.05, 0.04, 0.03))
    V = np.vstack([b1.vertices, np.asarray(b2.vertices) + [0.05, 0, 0]])
    F = np.vstack([b1.faces, np.asarray(b2.faces) + 8])
    _, first, inverse = np.unique(np.round(V, 9), axis=0, return_index=True, return_inverse=True)
    shape = prepare_for_match(V, first[inverse.reshape(-1)][F], "welded")
    assert any("non-manifold edges kept" in n for n in shape.notes), shape.notes


def test_a_large_mesh_is_simplified_for_matching_and_the_maps_lifted_back():
    s = trimesh.creation.icosphere(subdivisions=4, radius=0.05)  # 2562 vertices
    V, F = np.asarray(s.vertices) * [1.5, 1.0, 0.8], np.asarray(s.faces)
    shape = prepare_for_match(V, F, "big", max_vertices=600)
    assert any("simplified to" in n for n in shape.notes)
    assert len(shape.vertices) <= 700 and shape.from_file.shape == (len(V),)
    # a file vertex's matched vertex is near it, and a matched vertex's file vertex too
    assert np.linalg.norm(shape.vertices[shape.from_file] - V, axis=1).max() < 0.01
    assert np.linalg.norm(V[shape.to_file] - shape.vertices, axis=1).max() < 0.01


def test_comparable_pieces_are_refused():
    b = trimesh.creation.box(extents=(0.05, 0.04, 0.03))
    V = np.vstack([b.vertices, np.asarray(b.vertices) + [0.2, 0, 0]])
    F = np.vstack([b.faces, np.asarray(b.faces) + 8])
    with pytest.raises(InvalidInputError, match="in 2 pieces"):
        prepare_for_match(V, F, "two")


@pytest.mark.parametrize("args, message", [
    (["A", "B", "--out", "maps.txt"], "--out must end in .npz"),
    (["A", "B", "--method", "cpd", "--refine", "zoomout"], "options of --method fm"),
    (["A", "nosuch.ply"], "no such file"),
    (["A", "B", "--method", "icp", "--truth", "SHORT"], "indices for"),
    (["A", "B", "--method", "icp", "--truth", "TRUTH"], "--one-based says which"),
    (["A", "B", "--descriptor", "sift"], "'sift' is not one of"),
])
def test_bad_input_is_a_message_and_exit_2(pair, tmp_path, args, message):
    d, _ = pair
    (tmp_path / "short.txt").write_text("1 2 3\n")
    files = {"A": str(d / "A.off"), "B": str(d / "B.obj"), "SHORT": str(tmp_path / "short.txt"),
             "TRUTH": str(d / "truth.txt"), "maps.txt": str(tmp_path / "maps.txt"),
             "nosuch.ply": str(tmp_path / "nosuch.ply")}
    out = runner.invoke(app, ["correspond", *[files.get(a, a) for a in args]])
    assert out.exit_code == 2, out.output
    assert message in _flat(out.output), out.output
    if "nosuch.ply" in args:  # refused before the line that says the match starts
        assert "matching" not in out.output


@pytest.mark.parametrize("args, message", [
    (["--truth", "SHORT"], "3 indices for"),
    (["--truth", "TWO_COLUMNS"], "2 columns"),
    (["--truth", "EMPTY"], "0 indices for"),
    (["--truth", "HALF"], "must be integers, got 0.5"),
    (["--truth", "nosuch.txt"], "nosuch.txt: no such file"),
    (["--one-based"], "pass --truth FILE with it"),
    (["--out", "A/maps.npz"], "is not a directory"),
    (["--out", "DIR.npz"], "is a directory"),
    (["--out", "TMP"], "is a directory; name a .npz file"),
])
def test_a_bad_truth_or_out_is_refused_before_the_match_runs(pair, tmp_path, monkeypatch, args, message):
    """What depends only on the files is checked before the match (a minute on a large
    pair), not after it: the match here would fail the test if it ran."""
    from pipeline.match import files as match_files

    def no_match(*a, **kw):
        raise AssertionError("the match ran before the check")

    monkeypatch.setattr(match_files, "correspond_shapes", no_match)
    d, perm = pair
    (tmp_path / "short.txt").write_text("1 2 3\n")
    np.savetxt(tmp_path / "two.txt", np.c_[perm, perm], fmt="%d")
    (tmp_path / "empty.txt").write_text("")
    np.savetxt(tmp_path / "half.txt", np.r_[0.5, perm[1:]], fmt="%g")
    (tmp_path / "dir.npz").mkdir()
    files = {"SHORT": tmp_path / "short.txt", "TWO_COLUMNS": tmp_path / "two.txt", "EMPTY": tmp_path / "empty.txt",
             "HALF": tmp_path / "half.txt", "nosuch.txt": tmp_path / "nosuch.txt",
             "A/maps.npz": d / "A.off" / "maps.npz", "DIR.npz": tmp_path / "dir.npz", "TMP": tmp_path}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's empty-file warning is not the message
        out = runner.invoke(app, ["correspond", str(d / "A.off"), str(d / "B.obj"), "--out", str(tmp_path / "m.npz"),
                                  *[str(files.get(a, a)) for a in args]])
    assert out.exit_code == 2, out.output
    assert message in _flat(out.output), out.output
    assert not (tmp_path / "m.npz").exists()


def test_integral_floats_are_read_as_truth_indices(pair, tmp_path):
    """Some tools write indices as "12.0"; they are the same indices."""
    d, perm = pair
    np.savetxt(tmp_path / "floats.txt", perm.astype(float) + 1, fmt="%.1f")
    assert (read_truth(tmp_path / "floats.txt", len(perm), len(perm), one_based=True) == perm).all()


def test_a_jobs_maps_export_in_the_same_format(home, tmp_path):
    out = runner.invoke(app, ["match", "pliers", "-d", "1", "--perception", "groundtruth", "--vertices", "600",
                              "--method", "icp", "--json"])
    assert out.exit_code == 0, out.output
    job = json.loads(out.stdout)["job_id"]
    out = runner.invoke(app, ["results", job, "--export", str(tmp_path / "maps"), "--json"])
    assert out.exit_code == 0, out.output
    from pipeline.meshio import read_mesh

    z = np.load(tmp_path / "maps" / "pliers_d1_t1_icp.npz")
    params = json.loads(str(z["params"]))
    V1, _ = read_mesh(tmp_path / "maps" / params["source_mesh"])
    V2, _ = read_mesh(tmp_path / "maps" / params["target_mesh"])
    assert z["p2p_12"].shape == (len(V1),) and z["p2p_21"].shape == (len(V2),)
    assert z["p2p_12"].max() < len(V2) and params["method"] == "icp" and params["job_id"] == job
    out = runner.invoke(app, ["results", job, "--export", str(tmp_path / "maps" / "pliers_d1_t1_icp.npz")])
    assert out.exit_code == 2 and "is a file" in out.output
    # another job of the same names (another mesh size) into that folder: refused, nothing replaced
    out = runner.invoke(app, ["match", "pliers", "-d", "1", "--perception", "groundtruth", "--vertices", "500",
                              "--method", "icp", "--json"])
    other = json.loads(out.stdout)["job_id"]
    before = {p.name: p.read_bytes() for p in (tmp_path / "maps").iterdir()}
    out = runner.invoke(app, ["results", other, "--export", str(tmp_path / "maps")])
    assert out.exit_code == 2 and f"from job {job}'s export" in _flat(out.output), out.output
    assert {p.name: p.read_bytes() for p in (tmp_path / "maps").iterdir()} == before
    # the same job again: its own files, rewritten; the other job into its own folder
    assert runner.invoke(app, ["results", job, "--export", str(tmp_path / "maps")]).exit_code == 0
    assert runner.invoke(app, ["results", other, "--export", str(tmp_path / "other")]).exit_code == 0
    assert len(read_mesh(tmp_path / "other" / "pliers_d0.ply")[0]) != len(V1)
    # a job on the same meshes (another method) shares them: its map goes beside them
    out = runner.invoke(app, ["match", "pliers", "-d", "1", "--perception", "groundtruth", "--vertices", "600",
                              "--method", "cpd", "--json"])
    same_meshes = json.loads(out.stdout)["job_id"]
    out = runner.invoke(app, ["results", same_meshes, "--export", str(tmp_path / "maps")])
    assert out.exit_code == 0, out.output
    assert {p.name for p in (tmp_path / "maps").iterdir()} == {*before, "pliers_d1_t1_cpd.npz"}
    # a file no export wrote is not replaced either
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "pliers_d0.ply").write_text("mine")
    out = runner.invoke(app, ["results", job, "--export", str(tmp_path / "foreign")])
    assert out.exit_code == 2 and "not in its fmgrasp-export.json" in _flat(out.output), out.output
    assert (tmp_path / "foreign" / "pliers_d0.ply").read_text() == "mine"


def test_a_variant_pair_shares_the_base_models_source_and_its_template():
    from pipeline.bench.match import dataset_pair
    from pipeline.bench.variants import variant_pair

    v = variant_pair("pliers-b", 0, 400)
    d = dataset_pair("pliers", 1, 400)
    np.testing.assert_array_equal(v.source.vertices, d.source.vertices)  # the base's model, remeshed alike
    # the target's ground truth indexes the base's template (shared by the variant)
    assert v.target_template.max() < objects.load_object("pliers", 0).mesh.n_vertices
    assert v.instance_0.name == "pliers"
    with pytest.raises(Exception, match="unknown variant"):
        variant_pair("pliers", 1)


def test_a_count_in_a_refusal_says_it_is_of_the_repaired_mesh():
    """An unmerged file of 960 vertices is matched as its 162: a "mesh has 162" refusal
    must not read as a wrong count of the file."""
    from pipeline.match.files import correspond_shapes

    m = trimesh.creation.icosphere(2)
    V = m.vertices[m.faces].reshape(-1, 3)
    shape = prepare_for_match(V, np.arange(len(V)).reshape(-1, 3), "dup")
    with pytest.raises(InvalidInputError, match="mesh has 162 .*A 162 of the file's 960"):
        correspond_shapes(shape, shape, "fm", k=500)


def test_an_export_interrupted_half_way_is_completed_by_running_it_again(home, tmp_path, monkeypatch):
    from workers import export, jobs
    from workers.executor import get_store
    from workers.settings import load_settings

    out = runner.invoke(app, ["match", "pliers", "-d", "1", "--perception", "groundtruth", "--vertices", "600",
                              "--method", "icp", "--json"])
    record = jobs.read_job(load_settings().jobs_dir, json.loads(out.stdout)["job_id"])
    real, calls = export.write_mesh, []

    def dies_on_the_second(path, *a):
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt
        real(path, *a)

    monkeypatch.setattr(export, "write_mesh", dies_on_the_second)
    with pytest.raises(KeyboardInterrupt):
        export.export_maps(get_store(), record, tmp_path / "maps")
    assert sorted(p.name for p in (tmp_path / "maps").iterdir()) == ["fmgrasp-export.json", "pliers_d0.ply"]
    monkeypatch.setattr(export, "write_mesh", real)
    written = export.export_maps(get_store(), record, tmp_path / "maps")
    assert sorted(p.name for p in written) == ["pliers_d0.ply", "pliers_d1_t1.ply", "pliers_d1_t1_icp.npz"]


def test_a_variant_targets_export_is_named_for_the_variant(home, tmp_path):
    """`match pliers --target pliers-b`: the target mesh is pliers-b's, and its file says so."""
    out = runner.invoke(app, ["match", "pliers", "--target", "pliers-b", "-d", "2", "--perception", "groundtruth",
                              "--vertices", "600", "--method", "icp", "--json"])
    assert out.exit_code == 0, out.output
    job = json.loads(out.stdout)["job_id"]
    assert runner.invoke(app, ["results", job, "--export", str(tmp_path / "maps")]).exit_code == 0
    names = sorted(p.name for p in (tmp_path / "maps").iterdir())
    assert names == ["fmgrasp-export.json", "pliers-b_d2_t1.ply", "pliers-b_d2_t1_icp.npz", "pliers_d0.ply"]
    params = json.loads(str(np.load(tmp_path / "maps" / "pliers-b_d2_t1_icp.npz")["params"]))
    assert (params["source_mesh"], params["target_mesh"]) == ("pliers_d0.ply", "pliers-b_d2_t1.ply")
