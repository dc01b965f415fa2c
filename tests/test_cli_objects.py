"""`fmgrasp objects`: table, --json, export, render, bad input."""

import json

import trimesh
from typer.testing import CliRunner

from cli.main import app
from pipeline import objects

runner = CliRunner()


def test_objects_table_and_json():
    out = runner.invoke(app, ["objects"])
    assert out.exit_code == 0, out.output
    for name in objects.OBJECT_NAMES:
        assert name in out.stdout
    doc = json.loads(runner.invoke(app, ["objects", "--json"]).stdout)
    assert [d["object"] for d in doc if "variant_of" not in d] == list(objects.OBJECT_NAMES)  # then the variants
    by_name = {d["object"]: d for d in doc}
    assert by_name["teddy"]["region"] == "right_arm" and "left_arm" in by_name["teddy"]["parts"]
    assert by_name["cable"]["region"] == "plug"
    assert all(2000 <= d["vertices"] <= 6000 and len(d["deformations"]) == 5 for d in doc)


def test_export_writes_the_mesh(tmp_path):
    out = tmp_path / "pliers3.obj"
    res = runner.invoke(app, ["objects", "export", "pliers", "--deformation", "3", "--out", str(out)])
    assert res.exit_code == 0, res.output
    m = trimesh.load(out, process=False)
    inst = objects.load_object("pliers", 3)
    assert len(m.vertices) == inst.mesh.n_vertices
    assert abs(m.vertices - inst.mesh.vertices).max() < 1e-5


def test_export_bad_input(tmp_path):
    r = runner.invoke(app, ["objects", "export", "spoon", "--out", str(tmp_path / "x.obj")])
    assert r.exit_code == 2 and "teddy" in r.output
    r = runner.invoke(app, ["objects", "export", "teddy", "-d", "5", "--out", str(tmp_path / "x.obj")])
    assert r.exit_code == 2
    r = runner.invoke(app, ["objects", "export", "teddy", "--out", str(tmp_path / "x.stl")])
    assert r.exit_code == 2 and ".obj" in r.output


def test_render_writes_a_png(tmp_path):
    out = tmp_path / "grid.png"
    r = runner.invoke(app, ["objects", "render", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 50_000
    r = runner.invoke(app, ["objects", "render", "--out", str(tmp_path)])
    assert r.exit_code == 2 and f"--out {tmp_path} is a directory; name a .png file" in " ".join(r.output.split())


def test_stats_reports_displacement_and_checks():
    r = runner.invoke(app, ["objects", "stats", "pliers", "--json"])
    assert r.exit_code == 0, r.output
    rows = json.loads(r.stdout)
    assert [row["deformation"] for row in rows] == [0, 1, 2, 3, 4]
    assert rows[0]["displacement_pct"] == 0.0
    assert all(row["displacement_pct"] >= 5 for row in rows[1:])
    assert all(row["watertight"] and row["components"] == 1 and row["self_intersections"] == 0 for row in rows)
    assert rows[4]["min_part_gap_mm"] < 5 <= min(row["min_part_gap_mm"] for row in rows[:4])
