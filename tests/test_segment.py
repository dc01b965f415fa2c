"""The segment stage: pure function, eager task through the store, recordings, CLI."""

import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline import objects
from pipeline.errors import InvalidInputError, UnknownNameError
from pipeline.segment import choose_region, part_overlap, segment

runner = CliRunner()


def _cli(*args):
    from cli.main import app

    return runner.invoke(app, list(args))


def test_kmeans_segments_are_seeded_canonical_and_cover_the_mesh():
    inst = objects.load_object("teddy", 0)
    a = segment(inst.mesh.vertices, 7, seed=0)
    b = segment(inst.mesh.vertices, 7, seed=0)
    assert a.n_segments == 7 and a.sizes().sum() == inst.mesh.n_vertices and (a.sizes() > 0).all()
    np.testing.assert_array_equal(a.labels, b.labels)
    # canonical numbering: centroids sorted by x, each the mean of its segment's vertices
    assert np.all(np.diff(np.round(a.centroids[:, 0] * 1000)) >= 0)
    for s in range(7):
        np.testing.assert_allclose(a.centroids[s], inst.mesh.vertices[a.labels == s].mean(0), atol=1e-12)


@pytest.mark.parametrize("name", objects.OBJECT_NAMES)
def test_region_by_part_name_is_the_segment_overlapping_it_most(name):
    part = objects.object_info(name).region_part
    inst = objects.load_object(name, 0)
    seg = segment(inst.mesh.vertices, 7, seed=0)
    mask = inst.part_mask(part)
    chosen = choose_region(seg, part, inst.labels, inst.part_names)
    inter = np.array([((seg.labels == s) & mask).sum() for s in range(7)])
    ious = inter / np.array([((seg.labels == s) | mask).sum() for s in range(7)])
    assert chosen == int(np.argmax(ious)) and ious[chosen] > 0.4
    # the segment is (nearly) all that part, or holds (nearly) all of it
    assert max(inter[chosen] / seg.sizes()[chosen], inter[chosen] / mask.sum()) > 0.9
    rows = part_overlap(seg, inst.labels, inst.part_names)
    assert part in dict(rows[chosen].composition)
    assert abs(sum(share for _, share in rows[chosen].composition) - 1) < 1e-9
    assert choose_region(seg, 3) == 3 and choose_region(seg, "3") == 3


def test_region_errors_are_clear():
    inst = objects.load_object("teddy", 0)
    seg = segment(inst.mesh.vertices, 7)
    with pytest.raises(UnknownNameError, match="right_arm"):
        choose_region(seg, "tail", inst.labels, inst.part_names)
    with pytest.raises(InvalidInputError, match=r"\[0, 6\]"):
        choose_region(seg, 7)
    with pytest.raises(InvalidInputError):
        segment(np.zeros((5, 2)))


def test_segments_task_is_cached_and_recorded(home):
    from workers import recording, service
    from workers.settings import load_settings

    s = load_settings()
    spec = {"object": "teddy", "deformation": 0, "clusters": 7, "seed": 0, "region": "right_arm",
            "perception": "groundtruth"}
    first = service.run_job("segments", spec, s)
    second = service.run_job("segments", spec, s)
    r1, r2 = first["result"], second["result"]
    assert [st["cache_hit"] for st in r1["stages"]] == [False, False, False]  # object_mesh, segment, region
    assert [st["cache_hit"] for st in r2["stages"]] == [True, True, True]
    seg1, seg2 = r1["outputs"]["segment"], r2["outputs"]["segment"]
    assert seg1["key"] == seg2["key"] and seg1["summary"] == seg2["summary"]
    assert sum(row["vertices"] for row in seg1["summary"]["segments"]) == objects.object_info("teddy").n_vertices
    chosen = r1["outputs"]["region"]["summary"]
    region = seg1["summary"]["segments"][chosen["segment"]]
    assert region["composition"]["right_arm"] > 0.4 and chosen["n_vertices"] == region["vertices"]

    # both jobs' recordings are complete, the cached one included
    from rerun.chunk import RrdReader

    for job in (first, second):
        files = recording.job_recordings(s.recordings_dir, job["job_id"])
        assert [f.name for f in files] == ["object_mesh-source.rrd", "region-source.rrd", "segment-source.rrd"]
        paths = set()
        for f in files:
            reader = RrdReader(str(f))
            assert reader.recordings()[0].recording_id == job["job_id"]
            paths |= set(reader.store().schema().entity_paths())
        assert {"/source/mesh", "/source/segments", "/source/region"} <= paths
        # no two pieces drawn on one spot: each lies in its own layout cell
        offsets = {e: t for f in files for e, t in _translations(f).items()
                   if e in ("/source/mesh", "/source/segments", "/source/region")}
        assert len(offsets) == 3 and len({tuple(t) for t in offsets.values()}) == 3


def test_a_damaged_cached_segmentation_is_recomputed_not_returned(home):
    from workers import service
    from workers.artifacts import LocalStore
    from workers.settings import load_settings

    s = load_settings()
    spec = {"object": "pliers", "deformation": 1, "clusters": 7, "seed": 0, "region": None,
            "perception": "groundtruth"}
    first = service.run_job("segments", spec, s)["result"]["outputs"]["segment"]
    npz = s.artifacts_dir / first["key"][:2] / first["key"] / "arrays.npz"
    data = bytearray(npz.read_bytes())
    data[-100] ^= 0xFF
    npz.write_bytes(bytes(data))
    again = service.run_job("segments", spec, s)["result"]
    assert [st["cache_hit"] for st in again["stages"]] == [True, False]  # the mesh is fine, the segments are not
    assert again["outputs"]["segment"]["summary"] == first["summary"]
    assert LocalStore(s.artifacts_dir).get(first["key"]).arrays["labels"].shape == (
        objects.object_info("pliers").n_vertices,)


def test_cli_segments_table_json_and_cache_hit(home, monkeypatch):
    out = _cli("segments", "teddy", "--json")
    assert out.exit_code == 0, out.output
    doc = json.loads(out.stdout)
    seg = doc["outputs"]["segment"]
    assert seg["cache_hit"] is False and len(seg["summary"]["segments"]) == 7
    out2 = _cli("segments", "teddy", "--json")
    assert all(st["cache_hit"] for st in json.loads(out2.stdout)["stages"])
    table = _cli("segments", "teddy")
    assert table.exit_code == 0
    assert "cache hit" in table.stdout and "right_arm" in table.stdout
    assert len([l for l in table.stdout.splitlines() if l[:1].isdigit()]) == 7

    job_id = doc["job_id"]
    st = _cli("status", job_id)
    assert st.exit_code == 0 and "done" in st.stdout
    res = _cli("results", job_id, "--json")
    assert json.loads(res.stdout)["outputs"]["segment"]["key"] == seg["key"]
    assert json.loads(res.stdout)["job_id"] == job_id  # as the command that ran it printed
    view = _cli("view", job_id, "--print")
    assert view.exit_code == 0 and view.stdout.count(".rrd") == 4  # scan, mesh, segment, region
    # no display (a server over ssh): the native viewer is not started, --web is offered
    import subprocess
    import sys

    for var in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(subprocess, "call", lambda *a, **k: pytest.fail("the viewer was started"))
    monkeypatch.setattr(sys, "platform", "linux")
    view = _cli("view", job_id)
    assert view.exit_code == 2 and "no display" in view.output and "--web" in view.output, view.output


def test_cli_bad_input_exits_2_with_a_message(home):
    out = _cli("segments", "banana")
    assert out.exit_code == 2
    assert all(name in out.output for name in objects.OBJECT_NAMES)
    out = _cli("segments", "teddy", "--deformation", "9")
    assert out.exit_code == 2 and "less than or equal to 4" in " ".join(re.sub("[│╭╮╰╯─]", " ", out.output).split())
    out = _cli("segments", "teddy", "--region", "tail")
    assert out.exit_code == 2 and "right_arm" in out.output
    assert _cli("status", "../../etc/passwd").exit_code == 2
    assert _cli("status", "0b0b0b0b-0b0b-4b0b-8b0b-0b0b0b0b0b0b").exit_code == 2


def _translations(path) -> dict:
    """{entity: its static Transform3D translation} in one .rrd file."""
    from rerun.chunk import RrdReader

    out = {}
    for chunk in RrdReader(str(path)).store().stream():
        batch = chunk.to_record_batch()
        if "Transform3D:translation" in batch.schema.names:
            out[chunk.entity_path] = batch.column("Transform3D:translation").to_pylist()[0][0]
    return out
