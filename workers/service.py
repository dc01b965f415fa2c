"""Build job graphs, submit them, wait, and keep the job record (DESIGN §4).

The CLI only calls this module: it names a job kind and its spec, and gets back the job
record with its result. Embedded mode runs the graph in-process; broker mode sends it to
workers and polls the chain, reporting each stage as it finishes.
"""

from __future__ import annotations

import contextlib
import os
import socket
import time
from typing import Any, Callable

from celery import chain, chord
from celery.canvas import Signature
from celery.signals import task_postrun

from pipeline.errors import PipelineError
from workers import app as app_module
from workers import jobs, tasks
from workers.settings import Settings

ProgressFn = Callable[[dict], None]


PERCEPTIONS = ("scan", "groundtruth")


def mesh_signature(ctx: dict, spec: dict, deformation: int) -> Signature:
    """The mesh a job uses for one shape: scanned and meshed (`perception: scan`, the
    default) or the true surface remeshed (`groundtruth`).

    The source (deformation 0) is scanned once per job with seed 0 (nominal placement);
    a target with its trial's seed (placement on the table and depth noise).
    """
    source = ctx.get("role", "source") == "source"
    if spec.get("perception", "scan") == "groundtruth":
        # Source and target get different remesh seeds, so they are never one
        # triangulation (the seeds of pipeline.match.benchmark.dataset_pair).
        seed = 0 if source else 1 + int(deformation)
        return tasks.object_mesh.si(ctx, {"object": spec["object"], "deformation": deformation,
                                          "vertices": spec.get("vertices"), "remesh_seed": seed})
    scan = tasks.scan.si(ctx, {"object": spec["object"], "deformation": deformation,
                               "views": spec.get("views", 15), "seed": 0 if source else int(ctx.get("trial", 1))})
    return chain(scan, tasks.mesh.s(ctx, {"vertices": spec.get("vertices") or 3000}))


def segments_graph(ctx: dict, spec: dict) -> Signature:
    """mesh → segment, for one object deformation (the model is a job's source, any
    other deformation one of its targets: the same mesh the job would use)."""
    d = int(spec["deformation"])
    ctx = {**ctx, "role": "source" if d == 0 else "target", "deformation": d,
           "trial": 0 if d == 0 else int(spec.get("trial", 1))}
    seg = tasks.segment.s(ctx, {"clusters": spec["clusters"], "seed": spec.get("seed", 0), "region": spec.get("region")})
    return chain(mesh_signature(ctx, spec, d), seg)


def match_graph(ctx: dict, spec: dict) -> Signature:
    """(source mesh [→ basis]) ‖ (target mesh [→ basis]) → match → match_eval."""
    method = spec["method"]
    source_ctx = {**ctx, "role": "source", "deformation": 0, "trial": 0}
    target_ctx = {**ctx, "role": "target", "deformation": spec["deformation"], "trial": int(spec.get("trial", 1))}
    branches = []
    for c, d in ((source_ctx, 0), (target_ctx, spec["deformation"])):
        mesh = mesh_signature(c, spec, d)
        branches.append(chain(mesh, tasks.basis.s(c, {"k": spec.get("k", 100)})) if method == "fm" else mesh)
    params = {"method": method, **spec.get("params", {})}
    match_ctx = {**target_ctx, "method": method}
    return chain(chord(branches, tasks.match.s(match_ctx, params)), tasks.match_eval.s(match_ctx))


def scan_graph(ctx: dict, spec: dict) -> Signature:
    """scan → mesh, for one object deformation and trial."""
    d = int(spec["deformation"])
    ctx = {**ctx, "role": "source" if d == 0 else "target", "deformation": d,
           "trial": 0 if d == 0 else int(spec.get("trial", 1))}
    return mesh_signature(ctx, {**spec, "perception": "scan"}, d)


GRAPHS: dict[str, Callable[[dict, dict], Signature]] = {
    "segments": segments_graph,
    "match": match_graph,
    "scan": scan_graph,
}


class BrokerUnavailableError(PipelineError):
    """Broken setup: the broker or the result backend does not answer, or is missing."""


def check_broker(settings: Settings, timeout: float = 5.0) -> None:
    """Raise BrokerUnavailableError unless the broker and the result backend of the app,
    configured from these settings, answer.

    Checked once before a job is submitted, so a wrong URL is a message and exit 2, not a
    traceback after Celery's retries.
    """
    if settings.eager:
        return
    if not settings.result_backend:
        raise BrokerUnavailableError(
            f"broker {redact(settings.broker_url)} has no result backend: set FMGRASP_RESULT_BACKEND "
            "(a redis:// broker is its own backend by default); jobs wait on their results"
        )
    try:
        with app_module.app.connection_for_write() as conn:
            conn.ensure_connection(max_retries=1, timeout=timeout)
    except Exception as e:  # kombu raises OperationalError, redis its own ConnectionError
        raise BrokerUnavailableError(f"cannot reach the broker {redact(settings.broker_url)}: {e}") from None
    backend = app_module.app.backend
    ping = getattr(getattr(backend, "client", None), "ping", None)
    if ping is not None:
        try:
            ping()
        except Exception as e:
            raise BrokerUnavailableError(
                f"cannot reach the result backend {redact(settings.result_backend)}: {e}") from None


def redact(url: str | None) -> str:
    """A broker URL without its password, for messages and job records."""
    if not url or "@" not in url or "://" not in url:
        return str(url)
    scheme, rest = url.split("://", 1)
    creds, host = rest.rsplit("@", 1)
    user = creds.split(":", 1)[0]
    return f"{scheme}://{user + ':***' if ':' in creds else user}@{host}"


class JobDetached(Exception):
    """The submitter stopped waiting (interrupt, timeout); the job goes on in the workers."""

    def __init__(self, job_id: str, reason: str):
        super().__init__(f"job {job_id} goes on in the workers ({reason}); `fmgrasp status {job_id}` follows it")
        self.job_id = job_id


def run_job(
    kind: str,
    spec: dict[str, Any],
    settings: Settings,
    *,
    progress: ProgressFn | None = None,
    timeout: float | None = None,
    wait: bool = True,
) -> dict[str, Any]:
    """Submit a job and return its record: final (done/failed) when waiting, else submitted.

    A PipelineError from a stage is re-raised after the record is marked failed. In broker
    mode an interrupt or timeout while waiting raises JobDetached and leaves the record
    running: the workers finish the job and `refresh` completes the record.
    """
    if not wait and settings.eager:
        raise ValueError("not waiting needs a broker: in embedded mode the job runs in this process")
    app_module.configure(settings)
    check_broker(settings)
    record = jobs.create_job(settings.jobs_dir, kind, spec, settings.broker_url)
    graph = GRAPHS[kind]({"job_id": record["job_id"]}, spec)
    if settings.eager:
        # the job runs in this process: say which, so `status` can tell a job that is
        # still running from one whose process died (its finished stages stay cached)
        extra = {"status": "running", "pid": os.getpid(), "host": socket.gethostname()}
    else:
        # the final task's id is fixed before anything is published, so a submitter that
        # dies right after publishing still leaves a record `refresh` can complete
        extra = {"broker": redact(settings.broker_url), "task_id": graph.freeze().id}
    record = jobs.write_job(settings.jobs_dir, {**record, **extra})
    try:
        with _eager_progress(progress if settings.eager else None):
            async_result = graph.apply_async()  # embedded mode: runs the whole job here
    except BaseException as e:
        jobs.write_job(settings.jobs_dir, {**record, "status": "failed", "error": f"{type(e).__name__}: {e}"})
        raise
    record = jobs.write_job(settings.jobs_dir, {**record, "status": "running", "task_id": async_result.id})
    if not wait:
        return record
    try:
        if not settings.eager:
            _wait(async_result, progress, timeout)
        result = async_result.get(timeout=timeout, propagate=True, disable_sync_subtasks=False)
    except (KeyboardInterrupt, TimeoutError) as e:
        if settings.eager:
            raise
        raise JobDetached(record["job_id"], type(e).__name__) from None
    except BaseException as e:
        jobs.write_job(settings.jobs_dir, {**record, "status": "failed", "error": f"{type(e).__name__}: {e}"})
        raise
    return jobs.write_job(settings.jobs_dir, {**record, "status": "done", "result": result})


@contextlib.contextmanager
def _eager_progress(progress: ProgressFn | None):
    """In embedded mode, report each stage as it finishes (Celery's task_postrun fires
    in-process for eager tasks too)."""
    if progress is None:
        yield
        return

    def on_postrun(sender=None, retval=None, state=None, **_):
        if state == "SUCCESS" and isinstance(retval, dict) and "stage" in retval:
            progress(retval)

    task_postrun.connect(on_postrun, weak=False)
    try:
        yield
    finally:
        task_postrun.disconnect(on_postrun)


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
    """Complete a record whose submitter died: from the result backend (broker mode), or
    as failed when the process that ran an embedded job is gone."""
    if record["status"] in ("done", "failed"):
        return record
    if record.get("mode") == "embedded":
        if record.get("host") == socket.gethostname() and record.get("pid") and not _alive(record["pid"]):
            return jobs.write_job(settings.jobs_dir, {
                **record, "status": "failed",
                "error": f"interrupted: the process that ran it (pid {record['pid']}) ended; "
                         "run the command again, finished stages come from the cache"})
        return record
    if settings.eager:
        return {**record, "hint": f"it runs through a broker ({record.get('broker', '?')}): "
                                  "pass --broker URL or set FMGRASP_BROKER_URL to follow it"}
    if not record.get("task_id"):
        return record
    app_module.configure(settings)
    check_broker(settings)
    r = app_module.app.AsyncResult(record["task_id"])
    if r.successful():
        return jobs.write_job(settings.jobs_dir, {**record, "status": "done", "result": r.result})
    if r.failed():
        return jobs.write_job(settings.jobs_dir, {**record, "status": "failed",
                                                  "error": f"{type(r.result).__name__}: {r.result}"})
    return {**record, "celery_state": r.state}


def _alive(pid: int) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
