"""Build job graphs, submit them, wait, and keep the job record (DESIGN §4).

The CLI only calls this module: it names a job kind and its spec, and gets back the job
record with its result. Embedded mode runs the graph in-process; broker mode sends it to
workers and polls the chain, reporting each stage as it finishes.
"""

from __future__ import annotations

import time
from typing import Any, Callable

from celery import chain
from celery.canvas import Signature

from workers import app as app_module
from workers import jobs, tasks
from workers.settings import Settings

ProgressFn = Callable[[dict], None]


def segments_graph(ctx: dict, spec: dict) -> Signature:
    """mesh → segment, for one object deformation."""
    mesh = tasks.object_mesh.si(ctx, {"object": spec["object"], "deformation": spec["deformation"]})
    seg = tasks.segment.s(ctx, {"clusters": spec["clusters"], "seed": spec.get("seed", 0), "region": spec.get("region")})
    return chain(mesh, seg)


GRAPHS: dict[str, Callable[[dict, dict], Signature]] = {
    "segments": segments_graph,
}


def run_job(
    kind: str,
    spec: dict[str, Any],
    settings: Settings,
    *,
    progress: ProgressFn | None = None,
    timeout: float | None = None,
) -> dict[str, Any]:
    """Submit a job, wait for it, and return its final record (status done or failed).

    A PipelineError from a stage is re-raised after the record is marked failed.
    """
    app_module.configure(settings)
    record = jobs.create_job(settings.jobs_dir, kind, spec, settings.broker_url)
    ctx = {"job_id": record["job_id"], "role": "source", "deformation": spec.get("deformation", 0), "trial": 0}
    graph = GRAPHS[kind](ctx, spec)
    try:
        async_result = graph.apply_async()
        record = jobs.write_job(settings.jobs_dir, {**record, "status": "running", "task_id": async_result.id})
        if not settings.eager:
            _wait(async_result, progress, timeout)
        result = async_result.get(timeout=timeout, propagate=True, disable_sync_subtasks=False)
    except BaseException as e:
        jobs.write_job(settings.jobs_dir, {**record, "status": "failed", "error": f"{type(e).__name__}: {e}"})
        raise
    if progress and settings.eager:
        for stage in [*result.get("trace", []), result]:
            progress(stage)
    return jobs.write_job(settings.jobs_dir, {**record, "status": "done", "result": result})


def _wait(final, progress: ProgressFn | None, timeout: float | None) -> None:
    """Poll a chain's results (first stage first), reporting each as it completes."""
    chain_results = []
    node = final
    while node is not None:
        chain_results.append(node)
        node = node.parent
    chain_results.reverse()
    reported: set[str] = set()
    deadline = None if timeout is None else time.monotonic() + timeout
    while True:
        for r in chain_results:
            if r.id not in reported and r.ready():
                reported.add(r.id)
                if r.successful() and progress:
                    progress(r.result)
        if final.ready():
            return
        if deadline is not None and time.monotonic() > deadline:
            raise TimeoutError(f"job did not finish within {timeout:.0f} s; it goes on in the workers")
        time.sleep(0.2)


def refresh(settings: Settings, record: dict[str, Any]) -> dict[str, Any]:
    """Complete a record whose submitter died, from the result backend (broker mode)."""
    if record["status"] in ("done", "failed") or not record.get("task_id") or settings.eager:
        return record
    app_module.configure(settings)
    r = app_module.app.AsyncResult(record["task_id"])
    if r.successful():
        return jobs.write_job(settings.jobs_dir, {**record, "status": "done", "result": r.result})
    if r.failed():
        return jobs.write_job(settings.jobs_dir, {**record, "status": "failed", "error": repr(r.result)})
    return {**record, "celery_state": r.state}
