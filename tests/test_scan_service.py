"""Scan and mesh as a service: cached tasks, what they report, the recording."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app

runner = CliRunner()


@pytest.mark.slow
def test_cli_scan_reports_the_mesh_and_a_second_scan_is_a_cache_hit(home):
    out = runner.invoke(app, ["scan", "cable", "-d", "1", "--views", "9", "--json"])
    assert out.exit_code == 0, out.output
    doc = json.loads(out.stdout)
    scan, mesh = doc["outputs"]["scan"], doc["outputs"]["mesh"]
    assert [st["stage"] for st in doc["stages"]] == ["scan", "mesh"]
    assert scan["summary"]["seed"] == 1 and scan["summary"]["stats"]["n_reached"] == 9
    assert scan["summary"]["n_points"] > 2000
    m = mesh["summary"]
    assert m["perception"] == "scan" and m["watertight"] is True
    assert abs(m["n_vertices"] - 3000) <= 30
    err = m["reconstruction_error"]
    assert err["mean_frac"] <= 0.01 and err["hausdorff_frac"] <= 0.05
    assert {step for step, _ in scan["summary"]["timings"]} >= {"ik", "render", "backproject", "normals"}
    assert {step for step, _ in m["timings"]} >= {"poisson", "decimate"}

    again = json.loads(runner.invoke(app, ["scan", "cable", "-d", "1", "--views", "9", "--json"]).stdout)
    assert [st["cache_hit"] for st in again["stages"]] == [True, True]
    assert again["outputs"]["mesh"]["key"] == mesh["key"]
    other_seed = json.loads(runner.invoke(app, ["scan", "cable", "-d", "1", "--views", "9", "--seed", "2",
                                                "--json"]).stdout)
    assert [st["cache_hit"] for st in other_seed["stages"]] == [False, False]
    assert other_seed["outputs"]["mesh"]["key"] != mesh["key"]

    text = runner.invoke(app, ["scan", "cable", "-d", "1", "--views", "9"])
    assert text.exit_code == 0 and "watertight" in text.stdout and "views reached        9/9" in text.stdout


def test_scan_recording_has_cameras_depth_arm_cloud_and_mesh(home):
    from rerun.chunk import RrdReader

    from workers import recording
    from workers.executor import get_store
    from workers.settings import load_settings

    doc = json.loads(runner.invoke(app, ["scan", "pliers", "--views", "8", "--json"]).stdout)
    files = recording.job_recordings(load_settings().recordings_dir, doc["job_id"])
    assert [f.name for f in files] == ["mesh-source.rrd", "scan-source.rrd"]
    paths = set()
    for f in files:
        paths |= set(RrdReader(str(f)).store().schema().entity_paths())
    for view in range(8):
        assert {f"/source/scan/view_{view:02d}", f"/source/scan/view_{view:02d}/camera",
                f"/source/scan/view_{view:02d}/camera/depth", f"/source/scan/arm/view_{view:02d}"} <= paths
    # nothing but the camera's own image under its pinhole
    assert not [p for p in paths if "/camera/" in p and not p.endswith("/camera/depth")]
    assert {"/source/scan/cloud", "/source/mesh"} <= paths

    # a second job's scan is a cache hit: its recording is complete but far smaller
    again = json.loads(runner.invoke(app, ["scan", "pliers", "--views", "8", "--json"]).stdout)
    size = {d["job_id"]: sum(f.stat().st_size for f in recording.job_recordings(load_settings().recordings_dir,
                                                                                d["job_id"])) for d in (doc, again)}
    assert size[again["job_id"]] < 0.25 * size[doc["job_id"]]
    hit_paths = set()
    for f in recording.job_recordings(load_settings().recordings_dir, again["job_id"]):
        hit_paths |= set(RrdReader(str(f)).store().schema().entity_paths())
    assert hit_paths == paths

    # the stored depth images (0.1 mm steps) see the object where the cloud is
    scan = get_store().get(doc["outputs"]["scan"]["key"])
    depth = scan.arrays["depth"]
    assert depth.shape == (8, 480, 640) and depth.dtype == np.uint16
    seen = depth > 0
    assert seen.mean() > 0.5  # the table fills most of every view
    assert np.isfinite(scan.arrays["view_base_from_camera"]).all()


def test_convex_parts_are_computed_once_and_rebuild_the_hulls(home):
    from pipeline import objects
    from pipeline.sim import ConvexParts
    from workers.executor import get_store, run_node

    ctx = {"job_id": "0b0b0b0b-0b0b-4b0b-8b0b-0b0b0b0b0b0b"}
    first = run_node("convex_parts", {"object": "pliers", "deformation": 2}, context=ctx)
    again = run_node("convex_parts", {"object": "pliers", "deformation": 2}, context=ctx)
    assert [first["cache_hit"], again["cache_hit"]] == [False, True] and first["key"] == again["key"]

    parts = ConvexParts.from_arrays(get_store().get(first["key"]).arrays)
    assert len(parts.hulls) == first["summary"]["n_hulls"] > 1
    # every hull lies within the object's bounding box grown by the reported bulge
    v = objects.load_object("pliers", 2).mesh.vertices
    lo, hi = v.min(0) - parts.max_bulge - 1e-6, v.max(0) + parts.max_bulge + 1e-6
    assert all(((h >= lo) & (h <= hi)).all() for h in parts.hulls)
    assert 0.9 < parts.volume_ratio < 1.6
