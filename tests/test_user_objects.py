"""Users' own mesh files: read in their vertex order, checked and repaired or refused
(each case a message and exit 2), imported into the catalogue and run like the dataset."""

from __future__ import annotations

import re

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from cli.main import app
from pipeline.errors import InvalidInputError
from pipeline.meshio import read_mesh, write_mesh
from pipeline.objects.user import parse_labels, prepare_mesh

runner = CliRunner()


def _flat(text: str) -> str:
    return " ".join(re.sub("[│╭╮╰╯─]", " ", text).split())


def _box(extents=(0.05, 0.04, 0.03), at=(0.0, 0.0, 0.0)):
    b = trimesh.creation.box(extents=extents)
    return np.asarray(b.vertices) + np.asarray(at), np.asarray(b.faces, dtype=np.int64)


def _capsule(bend: float = 0.0):
    """A 90 mm capsule of radius 14 mm along x, bent in the xy plane by `bend` (rad per
    metre); same vertex order for every bend (ground truth)."""
    c = trimesh.creation.capsule(height=0.062, radius=0.014, count=[24, 12])
    V = np.asarray(c.vertices)[:, [2, 0, 1]].copy()  # axis along x
    if bend:
        r = 1.0 / bend
        theta = V[:, 0] / r
        V = np.column_stack([(r - V[:, 1]) * np.sin(theta), r - (r - V[:, 1]) * np.cos(theta), V[:, 2]])
    return V, np.asarray(c.faces, dtype=np.int64)


@pytest.mark.parametrize("suffix", [".obj", ".off", ".ply", ".stl"])
def test_every_format_reads_back_in_the_files_vertex_order(tmp_path, suffix):
    V, F = _capsule()
    perm = np.random.default_rng(0).permutation(len(V))  # an order no loader would invent
    V_p, F_p = V[perm], np.argsort(perm)[F]
    path = tmp_path / f"m{suffix}"
    write_mesh(path, V_p, F_p)
    V2, F2 = read_mesh(path)
    if suffix == ".stl":  # three vertices per triangle: the repair merges them back
        mesh, notes, kept = prepare_mesh(V2, F2, name=path.name)
        assert any("merged" in n for n in notes)
        assert mesh.n_vertices == len(V)
        return
    np.testing.assert_allclose(V2, V_p, atol=1e-6)
    np.testing.assert_array_equal(F2, F_p)


def test_polygons_and_negative_obj_indices_become_triangle_fans(tmp_path):
    (tmp_path / "q.obj").write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf -4 -3 -2 -1\n")
    V, F = read_mesh(tmp_path / "q.obj")
    np.testing.assert_array_equal(F, [[0, 1, 2], [0, 2, 3]])


@pytest.mark.parametrize("content, message", [
    (b"", "empty file"),
    (b"hello, I am not a mesh\n", "no vertices"),
    (b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
    (b"v 0 0 zero\n", "a vertex needs three numbers"),
    (b"\x00\xff\x10binary", "not a text"),
])
def test_a_file_that_is_not_a_mesh_is_refused(tmp_path, content, message):
    path = tmp_path / "bad.obj"
    path.write_bytes(content)
    with pytest.raises(InvalidInputError, match=message):
        read_mesh(path)


def test_unknown_suffix_and_missing_file_are_refused(tmp_path):
    with pytest.raises(InvalidInputError, match="unsupported mesh format"):
        read_mesh(tmp_path / "m.fbx")
    with pytest.raises(InvalidInputError, match="no such file"):
        read_mesh(tmp_path / "none.ply")
    (tmp_path / "x.ply").write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(InvalidInputError, match="not a readable|no vertices"):
        read_mesh(tmp_path / "x.ply")
    # a vertex element without its y: the missing property is named, not trimesh's KeyError
    (tmp_path / "xonly.ply").write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nend_header\n1\n2\n3\n")
    with pytest.raises(InvalidInputError, match=r"xonly.ply: not a readable .ply mesh \(it lacks 'y'\)"):
        read_mesh(tmp_path / "xonly.ply")


def test_a_clean_mesh_is_only_placed_on_the_table():
    V, F = _box(at=(1.0, 2.0, 3.0))
    mesh, notes, kept = prepare_mesh(V, F)
    assert notes == []
    np.testing.assert_array_equal(kept, np.arange(len(V)))
    assert mesh.vertices[:, 2].min() == pytest.approx(0.0)
    np.testing.assert_allclose((mesh.vertices.max(0) + mesh.vertices.min(0))[:2], 0.0, atol=1e-12)


@pytest.mark.parametrize("case, message", [
    ("nan", "NaN or infinite"),
    ("out_of_range", "faces index vertices outside"),
    ("pieces", "in 2 pieces"),
    ("huge", "2,000,000 vertices is more than"),
    ("km", "outside 0.02-0.6 m"),
    ("tiny", "outside 0.02-0.6 m"),
    ("self_intersecting", "self-intersecting"),
    ("nonmanifold", "non-manifold edges"),
])
def test_bad_meshes_are_refused_with_the_reason(case, message):
    V, F = _box()
    if case == "nan":
        V[3, 1] = np.nan
    elif case == "out_of_range":
        F = F.copy()
        F[5, 2] = 8
    elif case == "pieces":
        V2, F2 = _box(at=(0.2, 0, 0))
        V, F = np.vstack([V, V2]), np.vstack([F, F2 + len(V)])
    elif case == "huge":
        V = np.vstack([V, np.zeros((2_000_000 - len(V), 3))])
    elif case == "km":
        V = V * 40_000  # 2 km
    elif case == "tiny":
        V = V * 0.004  # 0.2 mm
    elif case == "self_intersecting":
        V, F = _capsule()
        V = V.copy()
        top = np.argmax(V[:, 2])
        V[top, 2] = -0.02  # the top vertex pushed out through the bottom
    elif case == "nonmanifold":
        V2, F2 = _box(at=(0.05, 0, 0))  # a second box sharing... an edge, welded below
        V, F = np.vstack([V, V2]), np.vstack([F, F2 + len(V)])
        _, first, inverse = np.unique(np.round(V, 9), axis=0, return_index=True, return_inverse=True)
        F = first[inverse.reshape(-1)][F]
    with pytest.raises(InvalidInputError, match=message):
        prepare_mesh(V, F)


def test_a_size_that_fits_another_unit_says_which():
    V, F = _box()
    with pytest.raises(InvalidInputError, match="it fits with --units mm"):
        prepare_mesh(V * 1000, F, units="m")
    mesh, _, _ = prepare_mesh(V * 1000, F, units="mm")
    np.testing.assert_allclose(np.ptp(mesh.vertices, axis=0), [0.05, 0.04, 0.03], atol=1e-12)


def test_repairs_are_made_and_reported():
    # inward winding, a hole, a degenerate face, a repeated face, debris, an unused vertex
    V, F = _capsule()
    n = len(V)
    F = F[:, ::-1]  # inward
    F = F[1:]  # a hole (one triangle missing)
    F = np.vstack([F, [[0, 0, 1]], F[:1]])
    Vd, Fd = _box(extents=(0.002, 0.002, 0.002), at=(0.1, 0, 0))
    V = np.vstack([V, Vd, [[9.0, 9.0, 9.0]]])
    F = np.vstack([F, Fd + n])
    mesh, notes, kept = prepare_mesh(V, F)
    text = " | ".join(notes)
    for expected in ("degenerate", "repeated faces", "small piece", "unreferenced", "closed 1 hole", "outward"):
        assert expected in text, text
    # the debris' own vertices are named with it, not again among the unreferenced ones
    assert "dropped 1 small piece (" in text and f", {len(Vd)} vertices)" in text, text
    assert "dropped 1 unreferenced vertices" in text, text
    assert mesh.n_vertices == n
    np.testing.assert_array_equal(kept[:n], np.arange(n))
    assert (kept[n:] == -1).all()
    from pipeline.geometry import is_closed, signed_volume

    assert is_closed(mesh.faces) and signed_volume(mesh.vertices, mesh.faces) > 0


def test_labels_by_name_or_integer():
    labels, names = parse_labels("body handle handle jaw", 4)
    assert names == ("body", "handle", "jaw") and labels.tolist() == [0, 1, 1, 2]
    labels, names = parse_labels("0 3 3 7", 4)
    assert names == ("body", "part3", "part7") and labels.tolist() == [0, 1, 1, 2]
    with pytest.raises(InvalidInputError, match="3 labels for 4"):
        parse_labels("0 1 2", 4)
    with pytest.raises(InvalidInputError, match="mix integers and names"):
        parse_labels("body 1 handle 2", 4)


# --------------------------------------------------------------------------- the command


@pytest.fixture
def capsule_files(tmp_path):
    paths = []
    for k, bend in enumerate((0.0, 6.0, -5.0)):
        V, F = _capsule(bend)
        p = tmp_path / f"capsule{k}.ply"
        write_mesh(p, V, F)
        paths.append(str(p))
    return paths


@pytest.mark.parametrize("setup, args, message", [
    ("none", ["objects", "import", "teddy", "M", "D"], "'teddy' is a dataset object"),
    ("none", ["objects", "import", "Bad-Name", "M", "D"], "object name 'Bad-Name'"),
    ("none", ["objects", "import", "cap", "M", "D", "--units", "furlong"], "'furlong' is not one of"),
    ("none", ["objects", "import", "cap", "M", "D", "--density", "1"], "greater than or equal to 10"),
    ("garbage", ["objects", "import", "cap", "G", "D"], "no vertices"),
    ("nan", ["objects", "import", "cap", "M", "NAN"], "NaN or infinite"),
    ("labels", ["objects", "import", "cap", "M", "D", "--labels", "L"], "labels for"),
    ("none", ["objects", "import", "cap", "M", "D", "--units", "mm"], "outside 0.02-0.6 m"),
    ("none", ["run", "nosuch"], "unknown object 'nosuch'"),
    ("imported", ["run", "cap"], "choose its region with --region"),
    ("imported", ["run", "cap", "--region", "handle"], "cap has no named parts (imported without --labels)"),
    ("imported", ["run", "cap", "--region", "0", "-d", "3"], "unknown deformation 3"),
    ("imported", ["objects", "import", "cap", "M", "D"], "pass --force to replace it"),
    ("imported", ["table1", "--objects", "cap", "-d", "1"], "choose its region with --objects cap:SEGMENT"),
    ("imported", ["table1", "--objects", "cap:0", "-d", "3"], "unknown deformation 3 of cap; valid: 1, 2"),
    ("imported", ["objects", "import", "cap", "G", "D"], "pass --force to replace it"),  # before reading any file
])
def test_import_bad_input_is_a_message_and_exit_2(home, tmp_path, capsule_files, setup, args, message):
    files = {"M": capsule_files[0], "D": capsule_files[1], "G": str(tmp_path / "g.obj"),
             "NAN": str(tmp_path / "nan.off"), "L": str(tmp_path / "labels.txt")}
    (tmp_path / "g.obj").write_text("this is not a mesh\n")
    (tmp_path / "nan.off").write_text("OFF\n3 1 0\n0 0 0\nnan 0 0\n0 1 0\n3 0 1 2\n")
    (tmp_path / "labels.txt").write_text("1 2 3\n")
    if setup == "imported":
        assert runner.invoke(app, ["objects", "import", "cap", *capsule_files]).exit_code == 0
    out = runner.invoke(app, [files.get(a, a) for a in args])
    assert out.exit_code == 2, out.output
    assert message in _flat(out.output), out.output


def test_table1_of_an_imported_object_defaults_to_the_deformations_it_has(home, capsule_files, tmp_path, monkeypatch):
    """Two deformed meshes: `table1 --objects cap:0` runs C1-C2 (saying so), where the
    paper's default 1-4 would refuse; --objects with a dataset object too: the shared ones."""
    from pipeline.errors import PipelineError
    from workers import service

    assert runner.invoke(app, ["objects", "import", "cap", *capsule_files]).exit_code == 0
    specs = []

    def submitted(kind, spec, settings, progress=None):
        specs.append(spec)
        raise PipelineError("stopped before any work")

    monkeypatch.setattr(service, "run_job", submitted)
    for objects_arg in ("cap:0", "pliers,cap:0"):
        out = runner.invoke(app, ["table1", "--objects", objects_arg, "--out", str(tmp_path / "t")])
        assert out.exit_code == 2 and "stopped before any work" in out.output, out.output
        assert "cap has deformations 1-2: the table's columns are C1, C2" in _flat(out.stderr)
        assert specs[-1]["deformations"] == [1, 2]
    assert [s["objects"][0][0] for s in specs] == ["cap", "pliers"]


def test_import_lists_and_keys_follow_the_files(home, capsule_files, tmp_path):
    out = runner.invoke(app, ["objects", "import", "cap", *capsule_files])
    assert out.exit_code == 0, out.output
    assert "ground truth: yes" in out.output
    listing = runner.invoke(app, ["objects", "--json"])
    import json

    rows = {r["object"]: r for r in json.loads(listing.stdout)}
    assert rows["cap"]["deformations"] == 2 and rows["cap"]["ground_truth"] is True
    from workers import jobspecs
    from workers.settings import load_settings
    from workers import userobjects

    def scan_key():
        e = userobjects.load_entry(load_settings().home, "cap")
        g = jobspecs.build("j", "scan", {"object": "cap", "deformation": 1, "vertices": 3000,
                                         "digests": list(e.digests)})
        return g.outputs["scan"], e

    key_1, e1 = scan_key()
    # other files under the same name: another digest, so no stale result is served
    V, F = _capsule(3.0)
    write_mesh(tmp_path / "other.ply", V, F)
    out = runner.invoke(app, ["objects", "import", "cap", capsule_files[0], str(tmp_path / "other.ply"), "--force"])
    assert out.exit_code == 0, out.output
    key_2, e2 = scan_key()
    assert e1.digests[0] == e2.digests[0] and e1.digests[1] != e2.digests[1]
    assert key_1 != key_2


def test_stats_and_export_take_an_imported_object(home, capsule_files, tmp_path):
    """`fmgrasp objects` lists an imported object, so `stats` and `export` take it too
    (they refused it as unknown); even after `cache clear`, from the catalogue."""
    import json

    assert runner.invoke(app, ["objects", "import", "cap", *capsule_files]).exit_code == 0
    assert runner.invoke(app, ["cache", "clear", "--yes"]).exit_code == 0
    out = runner.invoke(app, ["objects", "stats", "cap", "--json"])
    assert out.exit_code == 0, out.output
    rows = json.loads(out.stdout)
    assert [r["deformation"] for r in rows] == [0, 1, 2] and rows[0]["displacement_pct"] == 0.0
    assert rows[1]["displacement_pct"] > 1 and all(r["watertight"] for r in rows)
    assert runner.invoke(app, ["objects", "export", "cap", "-d", "2", "-o", str(tmp_path / "c.ply")]).exit_code == 0
    V, _ = read_mesh(tmp_path / "c.ply")
    assert len(V) == rows[2]["vertices"]
    out = runner.invoke(app, ["objects", "export", "cap", "-d", "3", "-o", str(tmp_path / "c.ply")])
    assert out.exit_code == 2 and "deformation must be in 0..2 for cap, got 3" in out.output
    out = runner.invoke(app, ["objects", "stats", "nosuch"])
    assert out.exit_code == 2 and "unknown object 'nosuch'" in out.output and "cap" in out.output
    # the group's --json reaches the subcommands that print JSON (it was dropped) ...
    grouped = runner.invoke(app, ["objects", "--json", "stats", "cap"])
    assert grouped.exit_code == 0 and json.loads(grouped.stdout) == rows
    # ... and is refused by those that print none
    out = runner.invoke(app, ["objects", "--json", "export", "cap", "-o", str(tmp_path / "c.ply")])
    assert out.exit_code == 2 and "prints no JSON" in out.output



def test_segments_of_an_unlabelled_imported_object_need_no_region(home, capsule_files):
    """`segments` is where a user finds the index to pass as --region, so it must not ask
    for one; a part name on an object without parts says so (it listed no names)."""
    import json

    assert runner.invoke(app, ["objects", "import", "cap", *capsule_files]).exit_code == 0
    out = runner.invoke(app, ["segments", "cap", "--perception", "groundtruth", "--vertices", "800", "--json"])
    assert out.exit_code == 0, out.output
    assert "region" not in json.loads(out.stdout)["outputs"]
    text = runner.invoke(app, ["segments", "cap", "--perception", "groundtruth", "--vertices", "800"])
    assert text.exit_code == 0 and "7 segments" in text.stdout and "* region" not in text.stdout
    out = runner.invoke(app, ["segments", "cap", "--region", "handle"])
    assert out.exit_code == 2 and "cap has no named parts" in out.output, out.output
    out = runner.invoke(app, ["run", "cap", "-d", "1"])  # a job that needs a region still asks for one
    assert out.exit_code == 2 and "choose its region with --region" in out.output


@pytest.mark.slow
def test_an_imported_object_runs_the_full_job_even_after_the_cache_is_cleared(home, capsule_files, tmp_path):
    import json

    # a second target whose vertex order differs: no ground truth, so no part column
    assert runner.invoke(app, ["objects", "import", "cap", *capsule_files]).exit_code == 0
    assert runner.invoke(app, ["cache", "clear", "--yes"]).exit_code == 0
    out = runner.invoke(app, ["run", "cap", "--region", "0", "-d", "1", "--trials", "1", "--robot", "floating",
                              "--perception", "groundtruth", "--vertices", "800", "--json"])
    assert out.exit_code in (0, 1), out.output
    trial = json.loads(out.stdout)["outputs"]["results"]["summary"]["trials"][0]
    assert trial["object"] == "cap" and trial["part"] is not None

    V, F = _capsule(6.0)
    perm = np.random.default_rng(1).permutation(len(V))
    write_mesh(tmp_path / "shuffled.ply", V[perm], np.argsort(perm)[F])
    out = runner.invoke(app, ["objects", "import", "cap2", capsule_files[0], str(tmp_path / "shuffled.ply")])
    assert out.exit_code == 0 and "ground truth: no" in out.output, out.output
    out = runner.invoke(app, ["run", "cap2", "--region", "0", "--trials", "1", "--robot", "floating",
                              "--perception", "groundtruth", "--vertices", "800"])
    assert out.exit_code in (0, 1), out.output
    assert "FM Lift" in out.output and "FM Part" not in out.output


def test_an_imported_mesh_that_would_tip_over_is_imported_with_a_note(home, tmp_path):
    """Not refused (the simulation lets it settle), but said: a leaning copy's centre of
    mass lies outside what it stands on."""
    upright = trimesh.creation.capsule(height=0.1, radius=0.02)
    V = np.asarray(upright.vertices).copy()
    V[:, 0] += 0.6 * (V[:, 2] - V[:, 2].min())  # sheared: the top hangs 7 cm out
    write_mesh(tmp_path / "up.ply", np.asarray(upright.vertices), np.asarray(upright.faces))
    write_mesh(tmp_path / "lean.ply", V, np.asarray(upright.faces))
    out = runner.invoke(app, ["objects", "import", "lean", str(tmp_path / "up.ply"), str(tmp_path / "lean.ply")])
    assert out.exit_code == 0, out.output
    [note] = [line for line in out.output.splitlines() if "rests unstably" in line]
    assert note.strip().startswith("lean.ply:") and "mm outside its support" in note
