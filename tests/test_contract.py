"""The stage contract: keys from resolved parameters and derived code versions, checked
messages, graphs whose keys are known up front."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from pipeline.errors import InvalidInputError
from workers import versions
from workers.stages import STAGES

JOB = "0b0b0b0b-0b0b-4b0b-8b0b-0b0b0b0b0b0b"
MESH_KEY = "a" * 64


def test_an_explicit_default_is_the_same_key_and_a_changed_default_is_not(monkeypatch):
    from pipeline.match import fm

    match = STAGES["match"]
    inputs = {"source_mesh": MESH_KEY, "target_mesh": "b" * 64}
    implicit = match.key(match.resolve({"method": "fm"}), inputs)
    explicit = match.key(match.resolve({"method": "fm", "options": {"refine": "bcicp", "k": 100}}), inputs)
    assert implicit == explicit
    assert match.key(match.resolve({"method": "fm", "options": {"refine": "zoomout"}}), inputs) != implicit
    monkeypatch.setitem(fm.DEFAULTS, "k_fit", 31)  # a default changed without a VERSION bump
    assert match.key(match.resolve({"method": "fm"}), inputs) != implicit

    segment = STAGES["segment"]
    assert segment.key(segment.resolve({}), {"mesh": MESH_KEY}) == segment.key(
        segment.resolve({"clusters": 7, "seed": 0}), {"mesh": MESH_KEY})


def test_a_helper_module_version_reaches_the_keys_of_the_stages_that_use_it(monkeypatch, tmp_path):
    """refine.py and geometry.py have no stage of their own; bumping their VERSION must
    change the match key, and must not change the segment key (segment never imports them)."""
    closure = versions.module_closure("workers.stages.match")
    assert {"pipeline.match.refine", "pipeline.geometry", "pipeline.match.fm"} <= set(closure)
    assert "pipeline.match.refine" not in versions.module_closure("workers.stages.segment")

    match, segment = STAGES["match"], STAGES["segment"]
    m_inputs = {"source_mesh": MESH_KEY, "target_mesh": "b" * 64}
    before = (match.key(match.resolve({}), m_inputs), segment.key(segment.resolve({}), {"mesh": MESH_KEY}))

    copy = tmp_path / "refine.py"
    source = versions.module_path("pipeline.match.refine").read_text()
    assert "\nVERSION = " in source
    copy.write_text(source.replace("\nVERSION = ", "\nVERSION = 1000 + ", 1))
    real = versions.module_path
    monkeypatch.setattr(versions, "module_path",
                        lambda name: copy if name == "pipeline.match.refine" else real(name))
    for f in (versions._parsed, versions.module_closure):
        f.cache_clear()
    try:
        after = (match.key(match.resolve({}), m_inputs), segment.key(segment.resolve({}), {"mesh": MESH_KEY}))
    finally:
        for f in (versions._parsed, versions.module_closure):
            f.cache_clear()
    assert after[0] != before[0] and after[1] == before[1]


@pytest.mark.parametrize("name", sorted(STAGES))
def test_every_module_a_stage_depends_on_has_a_version(name):
    stage = STAGES[name]
    assert versions.unversioned(stage.module) == []
    assert stage.versions()["code"], "a stage with no pipeline code at all?"
    assert 0 < stage.limits[0] < stage.limits[1]


def test_parameters_and_inputs_are_checked_at_the_worker_too():
    seg = STAGES["segment"]
    for bad in ({"clusters": 0}, {"clusters": 7.5}, {"clusters": "7"}, {"seed": -1}, {"colour": "red"}):
        with pytest.raises(InvalidInputError):
            seg.resolve(bad)
    with pytest.raises(InvalidInputError, match="missing"):
        seg.check_inputs({})
    with pytest.raises(InvalidInputError, match="unknown input"):
        seg.check_inputs({"mesh": MESH_KEY, "other": MESH_KEY})
    with pytest.raises(InvalidInputError, match="64 lowercase hex"):
        seg.check_inputs({"mesh": "../../etc/passwd"})
    from workers.contract import Context

    for bad in ({"job_id": "x"}, {"job_id": JOB, "role": "villain"}, {"job_id": JOB, "trial": -1},
                {"job_id": JOB, "method": "a b"}, {"job_id": JOB, "extra": 1}, ["job_id"]):
        with pytest.raises(InvalidInputError):
            Context.from_dict(bad)
    assert Context.from_dict({"job_id": JOB, "role": "target", "deformation": 3, "trial": 1,
                              "method": "fm"}).part == "fm-d3-t1"


def test_an_input_of_the_wrong_kind_is_refused_by_name(home):
    from workers.executor import get_store, run_node

    mesh = run_node("object_mesh", {"object": "pliers", "deformation": 0, "vertices": None},
                    context={"job_id": JOB})["key"]
    seg = run_node("segment", {}, {"mesh": mesh}, {"job_id": JOB})["key"]
    with pytest.raises(InvalidInputError, match="must be a mesh artifact, got a segmentation"):
        run_node("segment", {}, {"mesh": seg}, {"job_id": JOB})
    assert get_store().exists(seg)


def test_a_graph_knows_every_key_before_anything_runs_and_shares_equal_nodes(home):
    from workers import jobspecs
    from workers.executor import run_embedded

    spec = {"object": "pliers", "deformation": 2, "perception": "groundtruth", "vertices": 1000, "method": "icp"}
    graph = jobspecs.build(JOB, "match", spec)
    assert [n.stage for n in graph.nodes.values()] == ["object_mesh", "object_mesh", "match", "match_eval"]
    again = jobspecs.build(JOB, "match", spec)
    assert list(again.nodes) == list(graph.nodes)  # deterministic
    results = run_embedded(graph)
    assert [r["key"] for r in results.values()] == list(graph.nodes)  # what ran is what was promised
    # a full job shares the source branch across trials and methods, and each target mesh across methods
    run = jobspecs.build(JOB, "run", {"object": "pliers", "region": "left_handle", "deformations": [1, 2],
                                      "methods": ["fm", "icp"], "trials": 2, "perception": "groundtruth",
                                      "vertices": 1000})
    count = {s: sum(n.stage == s for n in run.nodes.values()) for s in ("object_mesh", "plan", "match", "evaluate")}
    assert count == {"object_mesh": 1 + 2 * 2, "plan": 1, "match": 2 * 2 * 2, "evaluate": 8}
    source = run.nodes[run.outputs["plan"]].inputs["mesh"]
    assert len(run.nodes[source].contexts) == 1
    assert len(run.nodes[run.outputs["results"]].inputs["trials"]) == 8


def test_bad_specs_are_refused_before_any_record(home):
    from workers import jobs, service
    from workers.settings import load_settings

    s = load_settings()
    for kind, spec in (("match", {"object": "pliers", "deformation": 0}),
                       ("segments", {"object": "pliers", "deformation": 0, "clusters": 0}),
                       ("scan", {"object": "pliers", "deformation": 1, "views": 99, "vertices": 3000}),
                       ("teleport", {})):
        with pytest.raises(InvalidInputError):
            service.run_job(kind, spec, s)
    assert jobs.list_jobs(s.jobs_dir) == []


def test_a_cache_hit_reads_no_input(home, monkeypatch):
    """A stage whose artifact exists never opens its inputs (a scan's depth images are most
    of the bytes a mesh would otherwise read)."""
    from workers.executor import get_store, run_node

    mesh = run_node("object_mesh", {"object": "pliers", "deformation": 0, "vertices": None},
                    context={"job_id": JOB})["key"]
    basis = run_node("basis", {"k": 10}, {"mesh": mesh}, {"job_id": JOB})
    assert not basis["cache_hit"]
    shutil.rmtree(get_store().root / mesh[:2] / mesh)  # the input is gone ...
    again = run_node("basis", {"k": 10}, {"mesh": mesh}, {"job_id": JOB})
    assert again["cache_hit"] and again["key"] == basis["key"]  # ... and not needed
    assert np.isfinite(get_store().get(basis["key"]).arrays["evals"]).all()


def test_a_client_side_error_while_waiting_never_marks_the_job_failed(home, monkeypatch):
    """The workers may well finish a job whose submitter lost its backend connection: the
    record stays running (status completes it later), the command says how to follow it."""
    from dataclasses import replace

    from workers import executor, jobs, service
    from workers.settings import load_settings

    s = replace(load_settings(), broker_url="redis://127.0.0.1:1/0", result_backend="redis://127.0.0.1:1/0")
    published = []
    monkeypatch.setattr(service, "check_broker", lambda *a, **k: None)
    monkeypatch.setattr(executor, "publish", lambda node, key: published.append(node.stage))

    def backend_gone(*a, **k):
        raise ConnectionError("Error 111 connecting to 127.0.0.1:1. Connection refused.")

    monkeypatch.setattr(executor, "wait", backend_gone)
    spec = {"object": "pliers", "deformation": 0, "perception": "groundtruth", "vertices": None, "region": 1}
    with pytest.raises(service.JobDetached, match="status"):
        service.run_job("segments", spec, s)
    [record] = jobs.list_jobs(s.jobs_dir)
    assert record["status"] == "running" and record["graph"] and published == ["object_mesh"]
    assert [n["stage"] for n in record["nodes"]] == ["object_mesh", "segment", "region"]


def test_a_waiting_submitter_backs_off_while_nothing_finishes(monkeypatch):
    """Polls every `interval` while nodes land, 1.5x longer after each empty poll up to
    MAX_INTERVAL_S; and it only asks about nodes whose inputs have finished."""
    from workers import executor
    from workers.graph import Graph, Node

    g = Graph("job", "test")
    g.nodes["a"] = Node("scan", {}, {}, "a", "id-a")
    g.nodes["b"] = Node("mesh", {}, {"scan": "a"}, "b", "id-b")
    polls, asked, pauses = [0], [], []
    finish_at = {"id-a": 5, "id-b": 13}  # the poll on which each node's result appears

    class Result:
        def __init__(self, task_id):
            asked.append((polls[0], task_id))
            self.state = "SUCCESS" if polls[0] >= finish_at[task_id] else "PENDING"
            self.result = {"stage": "x", "key": task_id}

    class App:
        def AsyncResult(self, task_id):
            return Result(task_id)

    def sleep(s):
        pauses.append(round(s, 4))
        polls[0] += 1

    monkeypatch.setattr(executor.time, "sleep", sleep)
    results = executor.wait(g, App(), interval=0.25)
    assert set(results) == {"a", "b"}
    assert all(task == "id-a" for n, task in asked if n < 5)  # b is not polled before a finished
    grow = [0.375, 0.5625, 0.8438, 1.2656, 1.8984]
    # polls 0-4 empty, a lands on poll 5 (reset), 6-12 empty (capped), b lands on poll 13 (no pause after it)
    assert pauses == grow + [0.25] + grow + [executor.MAX_INTERVAL_S] * 2


def test_the_stall_check_warns_once_looks_again_and_never_ends_the_wait(monkeypatch, caplog):
    """While a task runs the check finds nothing to say and looks again a STALL_S later;
    a check that raises is ignored; once it has something to say it says it once."""
    import logging

    from workers import executor
    from workers.graph import Graph, Node

    g = Graph("job", "test")
    g.nodes["a"] = Node("scan", {}, {}, "a", "id-a")
    clock, checks = [0.0], []
    answers = [None, RuntimeError("ACL: no LRANGE"), "nobody consumes", "nobody consumes"]

    def stalled(graph, frontier):
        checks.append(clock[0])
        answer = answers[min(len(checks) - 1, len(answers) - 1)]
        if isinstance(answer, Exception):
            raise answer
        return answer

    class App:
        def AsyncResult(self, task_id):
            return type("R", (), {"state": "SUCCESS" if clock[0] > 200 else "PENDING",
                                  "result": {"stage": "scan", "key": "a"}})()

    def sleep(s):
        clock[0] += s

    monkeypatch.setattr(executor, "_stalled", stalled)
    monkeypatch.setattr(executor.time, "sleep", sleep)
    monkeypatch.setattr(executor.time, "monotonic", lambda: clock[0])
    with caplog.at_level(logging.WARNING, logger="workers.executor"):
        assert set(executor.wait(g, App(), interval=0.25)) == {"a"}
    assert len(checks) == 3  # nothing running -> looked again; raised -> again; said -> no more
    assert all(b - a > executor.STALL_S for a, b in zip(checks, checks[1:]))
    assert [r.getMessage() for r in caplog.records] == ["nobody consumes"]


def test_a_task_rides_out_a_broker_outage_around_its_work(monkeypatch, caplog):
    """The result backend down when a task starts, and the broker down when it publishes
    the next stages: the task still computes and returns its result (the artifact is
    stored; a waiting submitter or `fmgrasp resume` republishes), instead of failing the job."""
    import redis.exceptions

    from workers import contract, executor
    from workers.tasks import TASKS

    def refused(*_a, **_k):
        raise redis.exceptions.ConnectionError("Error 111 connecting to 127.0.0.1:6399. Connection refused.")

    class DownResult:
        state = property(refused)

    ran = {}
    task = TASKS["segment"]._get_current_object()  # the task, not its lazy proxy
    monkeypatch.setattr(executor, "liveness_client", lambda: (None, None))
    monkeypatch.setattr(executor, "get_store", lambda: "store")
    monkeypatch.setattr(executor, "publish_ready", refused)
    monkeypatch.setattr(contract, "run", lambda *a, **k: ran.setdefault("result", {"key": "k1", "stage": "segment"}))
    monkeypatch.setattr(task, "AsyncResult", lambda task_id: DownResult())
    task.push_request(id="task-1", is_eager=False)
    try:
        with caplog.at_level("WARNING", logger="workers.tasks"):
            out = task.run(params={}, inputs={}, contexts=[{"job_id": "0b5cbd2e-93f5-4a43-9c2f-1a6f4e0c7d21"}], key="k1",
                           graph="g1")
    finally:
        task.pop_request()
    assert out == {"key": "k1", "stage": "segment"} and ran
    messages = " ".join(r.getMessage() for r in caplog.records)
    assert "result backend does not answer" in messages and "next stages not published" in messages

    def disk_error(*_a, **_k):
        raise OSError(28, "No space left on device")

    # a store that cannot be read is no outage: the task fails and says so (else the job would wait)
    monkeypatch.setattr(executor, "publish_ready", disk_error)
    task.push_request(id="task-2", is_eager=False)
    try:
        with pytest.raises(OSError, match="No space left"):
            task.run(params={}, inputs={}, contexts=[{"job_id": "0b5cbd2e-93f5-4a43-9c2f-1a6f4e0c7d21"}], key="k1",
                     graph="g1")
    finally:
        task.pop_request()
