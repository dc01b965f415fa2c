"""The full job (plan, transfer, evaluate) eager on small cases, and the reduced Table I."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cli.main import app

runner = CliRunner()
JOB = "0b0b0b0b-0b0b-4b0b-8b0b-0b0b0b0b0b0b"
SMALL = ["--perception", "groundtruth", "--robot", "floating"]


@pytest.mark.slow
def test_the_full_job_runs_eager_and_its_recording_has_every_stage(home):
    out = runner.invoke(app, ["run", "pliers", "-d", "1", "--trials", "1", *SMALL, "--json"])
    assert out.exit_code == 0, out.output
    doc = json.loads(out.stdout)
    res = doc["outputs"]["results"]["summary"]
    [trial] = res["trials"]
    assert (trial["object"], trial["deformation"], trial["method"], trial["trial"]) == ("pliers", 1, "fm", 1)
    assert trial["lift"] and trial["rotate"] and trial["shake"] and trial["part"], trial
    assert trial["robot"] == "floating" and trial["transfer"]["chosen"] is not None
    assert res["table"]["totals"]["fm"] == {"trials": 1, "lift": 100.0, "rotate": 100.0, "shake": 100.0, "part": 100.0}
    assert res["protocol"]["grip_force_n"] == 50.0
    stages = [s["stage"] for s in doc["stages"]]
    assert stages.count("plan") == 1 and stages.count("evaluate") == 1 and stages[-1] == "results"

    from rerun.chunk import RrdReader

    from workers import recording
    from workers.settings import load_settings

    paths, timelines = set(), set()
    for f in recording.job_recordings(load_settings().recordings_dir, doc["job_id"]):
        store = RrdReader(str(f)).store()
        paths |= set(store.schema().entity_paths())
        timelines |= {c.name for c in store.schema().index_columns()}
    assert {"/source/region/grasps/00", "/transfer/fm/d1/t1/chosen/00", "/eval/fm/d1/t1/object",
            "/eval/fm/d1/t1/gripper", "/eval/fm/d1/t1/success/shake", "/match/fm/d1/t1/error"} <= paths
    assert "sim_time" in timelines

    # the human table, from the cache this time
    text = runner.invoke(app, ["run", "pliers", "-d", "1", "--trials", "1", *SMALL])
    assert text.exit_code == 0 and "pliers C1" in text.stdout and "lift ok rotate ok shake ok part ok" in text.stdout


@pytest.mark.slow
def test_no_stage_that_decides_reads_ground_truth(home):
    """Permuting the ground truth the mesh artifacts carry (template index, part labels)
    leaves the plan, the map and the transferred grasp unchanged (the region chosen by
    index, as a user's click)."""
    from workers.artifacts import artifact_key
    from workers.executor import get_store, run_node

    store = get_store()
    ctx = {"job_id": JOB}
    mctx = {"job_id": JOB, "role": "target", "deformation": 1, "trial": 1, "method": "fm"}
    originals = [run_node("object_mesh", {"object": "pliers", "deformation": d, "vertices": 3000,
                                          "remesh_seed": d, "placement_seed": d}, context=ctx)["key"] for d in (0, 1)]
    rng = np.random.default_rng(7)
    permuted = []
    for key in originals:
        a = store.get(key)
        arrays = dict(a.arrays)
        n_template = int(arrays["gt_template_index"].max()) + 1
        arrays["gt_template_index"] = rng.permutation(n_template)[arrays["gt_template_index"]]
        arrays["gt_part"] = rng.permutation(arrays["gt_part"])
        fake = artifact_key("object_mesh", 0, {"permuted": key}, {}, {})
        store.put(fake, "object_mesh", arrays, dict(a.meta))
        permuted.append(fake)
    region_index = run_node("region", {"choice": "left_handle"},
                            {"segmentation": run_node("segment", {}, {"mesh": originals[0]}, ctx)["key"],
                             "mesh": originals[0]}, ctx)["summary"]["segment"]
    outputs = []
    for source, target in (originals, permuted):
        seg = run_node("segment", {}, {"mesh": source}, ctx)["key"]
        region = run_node("region", {"choice": region_index}, {"segmentation": seg, "mesh": source}, ctx)["key"]
        plan = run_node("plan", {}, {"mesh": source, "region": region}, ctx)["key"]
        bases = {f"{r}_basis": run_node("basis", {}, {"mesh": m}, ctx)["key"]
                 for r, m in (("source", source), ("target", target))}
        match = run_node("match", {"method": "fm"}, {"source_mesh": source, "target_mesh": target, **bases}, mctx)["key"]
        moved = run_node("transfer", {}, {"grasps": plan, "source_mesh": source, "region": region,
                                          "target_mesh": target, "match": match}, mctx)["key"]
        outputs.append([store.get(k) for k in (plan, match, moved)])
    (plan_a, match_a, moved_a), (plan_b, match_b, moved_b) = outputs
    assert len(plan_a.arrays["score"]) > 0
    for name in plan_a.arrays:
        assert np.array_equal(plan_a.arrays[name], plan_b.arrays[name]), name
    for name in ("p2p_12", "p2p_21", "C_12"):
        assert np.array_equal(match_a.arrays[name], match_b.arrays[name]), name
    assert moved_a.meta["result"]["chosen"] is not None
    assert moved_a.meta["result"] == moved_b.meta["result"]


def test_a_trial_with_no_feasible_grasp_is_a_failed_trial_not_an_error(home):
    """Gripper boxes asked to stay 5 cm above the table: every grasp of the 13 mm thick
    pliers is rejected; the job finishes and the trial fails every test, with the reason."""
    from workers import service
    from workers.settings import load_settings

    spec = {"object": "pliers", "region": "left_handle", "deformations": [1], "methods": ["fm"], "trials": 1,
            "robot": "floating", "perception": "groundtruth", "vertices": 3000, "transfer": {"table_clearance": 0.05}}
    record = service.run_job("run", spec, load_settings())
    assert record["status"] == "done"
    [trial] = record["result"]["outputs"]["results"]["summary"]["trials"]
    assert not (trial["lift"] or trial["rotate"] or trial["shake"] or trial["part"])
    assert trial["transfer"]["chosen"] is None and "table_collision" in trial["transfer"]["rejections"]
    assert trial["failure"].startswith("no feasible grasp")


@pytest.mark.slow
def test_the_reduced_table_writes_files_that_parse(home, tmp_path, monkeypatch):
    out_dir = tmp_path / "t1"
    out = runner.invoke(app, ["table1", "--objects", "pliers", "-d", "1", "--trials", "1", "--methods", "fm,icp",
                              *SMALL, "--out", str(out_dir)])
    assert out.exit_code == 0, out.output
    doc = json.loads((out_dir / "table1.json").read_text())
    assert len(doc["trials"]) == 2 and doc["protocol"]["lift_height_m"] == 0.2
    for t in doc["trials"]:
        assert {"transfer", "slip", "seconds", "map_error", "contacts_object", "failure"} <= set(t)
    # the totals are the per-trial records' arithmetic
    for method, total in doc["table"]["totals"].items():
        mine = [t for t in doc["trials"] if t["method"] == method]
        assert total["lift"] == 100.0 * sum(t["lift"] for t in mine) / len(mine)
    rows = list(csv.DictReader((out_dir / "table1.csv").open()))
    assert [r["method"] for r in rows] == ["fm", "icp"] and rows[0]["lift"] in ("0", "1")
    assert [r["evaluate_cached"] for r in rows] == ["0", "0"]  # simulated here
    md = (out_dir / "table1.md").read_text()
    assert "| pliers C1 |" in md and "| Paper (Table I totals) |" in md and doc["job_id"] in md
    assert (out_dir / "table1.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # again, from the cache: the CSV says the trials were not simulated this time
    again = runner.invoke(app, ["table1", "--objects", "pliers", "-d", "1", "--trials", "1", "--methods", "fm,icp",
                                *SMALL, "--out", str(out_dir)])
    assert again.exit_code == 0
    assert [r["evaluate_cached"] for r in csv.DictReader((out_dir / "table1.csv").open())] == ["1", "1"]
    # a disk that fills while the figure is written: the earlier figure stays, the job is named
    png = (out_dir / "table1.png").read_bytes()

    def disk_full(totals, paper, path, title):
        path.write_bytes(b"\x89PNG half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("cli.plots.table1_figure", disk_full)
    full = runner.invoke(app, ["table1", "--objects", "pliers", "-d", "1", "--trials", "1", "--methods", "fm,icp",
                               *SMALL, "--out", str(out_dir)])
    assert full.exit_code == 2 and "No space left on device" in full.output, full.output
    newest = json.loads(runner.invoke(app, ["jobs", "--json"]).stdout)[-1]["job_id"]
    assert f"`fmgrasp results {newest}`" in " ".join(full.output.split()), full.output
    assert (out_dir / "table1.png").read_bytes() == png
    assert sorted(p.name for p in out_dir.iterdir()) == ["table1.csv", "table1.json", "table1.md", "table1.png"]
    # bad input: an unknown part, an unwritable directory
    assert runner.invoke(app, ["table1", "--objects", "pliers:nose"]).exit_code == 2
    (tmp_path / "file").write_text("")
    assert runner.invoke(app, ["table1", "--objects", "pliers", "--out", str(tmp_path / "file" / "x")]).exit_code == 2
