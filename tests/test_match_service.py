"""The match stage as a service: eager tasks through the store, recordings, CLI."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

runner = CliRunner()


def _cli(*args):
    from cli.main import app

    return runner.invoke(app, list(args))


@pytest.mark.slow
def test_cli_match_on_scanned_meshes_scores_the_map_and_second_call_is_cached(home):
    args = ["match", "teddy", "-d", "2", "--vertices", "1500"]
    out = _cli(*args, "--json")
    assert out.exit_code == 0, out.output
    doc = json.loads(out.stdout)
    s = doc["outputs"]["match_eval"]["summary"]
    assert doc["outputs"]["match"]["summary"]["method"] == "fm"
    assert s["perception"] == "scan" and s["n_vertices"] == [1500, 1500]
    assert s["mean_geodesic_error"] < 0.05
    assert min(s["region_accuracy"][p] for p in ("right_arm", "left_arm", "head")) >= 0.9
    stages = [r["stage"] for r in doc["stages"]]
    assert sorted(stages) == sorted(["scan", "mesh", "basis", "scan", "mesh", "basis", "match", "match_eval"])
    assert not any(r["cache_hit"] for r in doc["stages"])

    again = json.loads(_cli(*args, "--json").stdout)
    assert all(r["cache_hit"] for r in again["stages"])
    assert again["outputs"]["match_eval"]["summary"]["mean_geodesic_error"] == s["mean_geodesic_error"]
    # the explicit default refinement is the same job: nothing recomputed
    explicit = json.loads(_cli(*args, "--refine", "bcicp", "--json").stdout)
    assert all(r["cache_hit"] for r in explicit["stages"])

    # a baseline on the same meshes reuses them from the cache; only match and eval run
    icp = json.loads(_cli(*args, "--method", "icp", "--json").stdout)
    hits = [(r["stage"], r["cache_hit"]) for r in icp["stages"]]
    assert ("scan", True) in hits and ("mesh", True) in hits and ("match", False) in hits
    assert "basis" not in dict(hits)

    table = _cli(*args)
    assert table.exit_code == 0 and "cache hit" in table.stdout and "right_arm" in table.stdout


def test_match_recording_has_the_pulled_colours_and_the_error_map(home):
    from rerun.chunk import RrdReader

    from workers import recording
    from workers.settings import load_settings

    doc = json.loads(_cli("match", "cable", "-d", "1", "--vertices", "1000", "--method", "icp",
                          "--perception", "groundtruth", "--json").stdout)
    files = recording.job_recordings(load_settings().recordings_dir, doc["job_id"])
    paths = set()
    for f in files:
        paths |= set(RrdReader(str(f)).store().schema().entity_paths())
    assert {"/source/mesh", "/target/d1/t1/mesh", "/match/icp/d1/t1/source",
            "/match/icp/d1/t1/target_colored_by_source", "/match/icp/d1/t1/error"} <= paths


def test_match_never_reads_ground_truth(home):
    """Permuting the ground truth carried by the mesh artifacts leaves the map unchanged."""
    from workers.artifacts import artifact_key
    from workers.executor import get_store, run_node

    ctx = {"job_id": "0b0b0b0b-0b0b-4b0b-8b0b-0b0b0b0b0b0b", "role": "target", "deformation": 2, "trial": 1,
           "method": "fm"}
    store = get_store()
    meshes = [run_node("object_mesh", {"object": "teddy", "deformation": d, "vertices": 800, "remesh_seed": d},
                       context=ctx)["key"] for d in (0, 2)]
    rng = np.random.default_rng(0)
    permuted = []
    for m in meshes:
        a = store.get(m)
        arrays = dict(a.arrays)
        n_template = int(arrays["gt_template_index"].max()) + 1
        arrays["gt_template_index"] = rng.permutation(n_template)[arrays["gt_template_index"]]
        arrays["gt_part"] = rng.permutation(arrays["gt_part"])
        key = artifact_key("object_mesh", 0, {"permuted": m}, {}, {})
        store.put(key, "object_mesh", arrays, dict(a.meta))
        permuted.append(key)
    for method in ("fm", "icp"):
        maps = []
        for source, target in (meshes, permuted):
            inputs = {"source_mesh": source, "target_mesh": target}
            if method == "fm":
                inputs |= {"source_basis": run_node("basis", {"k": 100}, {"mesh": source}, ctx)["key"],
                           "target_basis": run_node("basis", {"k": 100}, {"mesh": target}, ctx)["key"]}
            r = run_node("match", {"method": method}, inputs, {**ctx, "method": method})
            maps.append(store.get(r["key"]).arrays)
        assert np.array_equal(maps[0]["p2p_21"], maps[1]["p2p_21"])
        assert np.array_equal(maps[0]["p2p_12"], maps[1]["p2p_12"])


def test_cli_match_bad_input_exits_2(home):
    r = _cli("match", "teddy", "--method", "magic")
    assert r.exit_code == 2 and "cpd" in r.output
    r = _cli("match", "teddy", "--method", "cpd", "--refine", "zoomout")
    assert r.exit_code == 2 and "fm only" in r.output
    r = _cli("match", "teddy", "--refine", "best")
    assert r.exit_code == 2 and "bcicp" in r.output
    r = _cli("match", "lamp")
    assert r.exit_code == 2 and "pliers" in r.output
    r = _cli("match", "teddy", "--perception", "groundtruth", "--seed", "5")  # would be ignored
    assert r.exit_code == 2 and "no effect" in r.output


def test_bench_match_json_carries_the_rows_and_the_blas_it_ran_with(home):
    from pipeline.bench.machine import blas

    out = _cli("bench", "match", "--objects", "pliers", "--deformations", "1", "--methods", "icp",
               "--perception", "groundtruth", "--vertices", "300", "--json")
    assert out.exit_code == 0, out.output
    doc = json.loads(out.stdout)
    assert [(r["object"], r["deformation"], r["method"]) for r in doc["rows"]] == [("pliers", 1, "icp")]
    assert doc["rows"][0]["n_vertices"][0] < 400 and 0 <= doc["rows"][0]["mean_geodesic_error"] < 1
    # the kernel the figures were timed with (`machine.blas`), as `bench machine` prints it
    assert doc["blas"] == blas() and any(line.startswith("openblas ") for line in doc["blas"])
    # the per-method totals the text prints, in the JSON too
    [(method, totals)] = doc["totals"].items()
    assert method == "icp" and totals["pairs"] == 1
    assert totals["mean_error"] == totals["max_error"] == doc["rows"][0]["mean_geodesic_error"]
    assert totals["sum_s"] == pytest.approx(doc["rows"][0]["timings"]["total"])
    assert "x 1 method rows" in out.stderr


def test_bench_match_bad_input_exits_2():
    assert _cli("bench", "match", "--methods", "fm,foo").exit_code == 2
    assert _cli("bench", "match", "--objects", "lamp").exit_code == 2
    assert _cli("bench", "match", "--deformations", "7").exit_code == 2


def test_match_eval_builds_one_geodesic_solver_per_source_mesh():
    """Every target of a model is scored on the same source: its solver (and the distance
    rows already computed) is reused by key, the oldest dropped past GEODESICS_KEPT."""
    from pipeline.bench.machine import torus
    from workers.artifacts import Artifact
    from workers.stages import match_eval

    V, F = torus(12, 10)
    meshes = [Artifact(f"{i:064x}", "mesh", {"vertices": V * (1 + i), "faces": F}) for i in range(6)]
    match_eval._GEODESICS.clear()
    first = match_eval.source_geodesics(meshes[0])
    first.rows([0, 1])
    again = match_eval.source_geodesics(meshes[0])
    assert again is first and set(again.rows([1])) == {0, 1}  # the rows computed before are kept
    for m in meshes[1:]:
        match_eval.source_geodesics(m)
    assert list(match_eval._GEODESICS) == [m.key for m in meshes[-match_eval.GEODESICS_KEPT:]]
    assert match_eval.source_geodesics(meshes[0]) is not first  # evicted, built anew
    assert match_eval.source_geodesics(meshes[5]).sqrt_area == pytest.approx(6 * first.sqrt_area)
    match_eval._GEODESICS.clear()


def test_an_embedded_match_says_which_candidates_the_matcher_tries(home):
    """Embedded, the matcher's long branches are said on stderr between the stage lines
    (a model -> variant pair opens the landmark candidates); --json prints none of them."""
    def args(deformation):
        return ["match", "cable", "--target", "cable-b", "-d", str(deformation), "--perception", "groundtruth",
                "--vertices", "600"]

    out = _cli(*args(1))
    assert out.exit_code == 0, out.output
    lines = out.stderr.splitlines()
    said = [i for i, line in enumerate(lines) if "landmark candidate" in line]
    assert [lines[i].split("landmark")[0].split()[-1] for i in said] == ["harmonic", "fraction"], lines
    assert said[-1] < next(i for i, line in enumerate(lines) if line.split()[:1] == ["match"])  # before its result
    # another deformation with --json: its match computed, the candidates run, nothing said
    again = _cli(*args(2), "--json")
    assert again.exit_code == 0, again.output
    match = json.loads(again.stdout)["outputs"]["match"]
    assert not match["cache_hit"] and "refine.fraction" in match["summary"]["timings"]
    assert "candidate" not in again.stderr
