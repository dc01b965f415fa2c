"""Submit jobs, wait for them, keep their records (docs/architecture.md, "Service").

The CLI only calls this module: it names a job kind and its spec, and gets back the job
record with its result. The job's graph (`workers.jobspecs`) is built, and so every
parameter checked, before anything runs. Embedded mode runs the graph in-process;
broker mode stores it, publishes its roots and polls the nodes' results, reporting each
as it lands.
"""

from __future__ import annotations

import os
import socket
from typing import Any, Callable

from pipeline.errors import InvalidInputError, PipelineError
from workers import app as app_module
from workers import executor, jobs, jobspecs
from workers.settings import Settings

ProgressFn = Callable[[dict], None]

PERCEPTIONS = jobspecs.PERCEPTIONS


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


class Terminated(KeyboardInterrupt):
    """SIGTERM while a command runs (`cli.common.run_guarded` raises it from the signal):
    an interrupt like Ctrl-C, named for what it was, so that a submitter stopped by a
    process manager says where its job is as one stopped by hand does."""


def stop_reason(e: BaseException) -> str:
    return "terminated" if isinstance(e, Terminated) else "interrupted"


class JobDetached(Exception):
    """The submitter stopped waiting (interrupt, timeout); the job goes on in the workers."""

    def __init__(self, job_id: str, reason: str):
        super().__init__(f"stopped waiting ({reason}): job {job_id} stays with the broker, for its workers to "
                         f"finish; `fmgrasp status {job_id} --follow` follows it")
        self.job_id = job_id
        self.terminated = reason == "terminated"


class JobInterrupted(Exception):
    """An in-process job stopped by an interrupt or SIGTERM; its record says failed, its
    finished stages stay cached."""

    def __init__(self, job_id: str, reason: str = "interrupted"):
        super().__init__(f"{reason}: job {job_id} stopped; the stages that finished are cached, and the same "
                         "command starts from them")
        self.job_id = job_id
        self.terminated = reason == "terminated"


def _failed(settings: Settings, record: dict, e: BaseException) -> dict:
    error = stop_reason(e) if isinstance(e, KeyboardInterrupt) else f"{type(e).__name__}: {e}"
    return jobs.write_job(settings.jobs_dir, {**record, "status": "failed", "error": error})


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

    A PipelineError from a stage is re-raised after the record is marked failed; a bad
    spec is refused before any record is written. In broker mode an interrupt or
    timeout while waiting raises JobDetached and leaves the record running: the workers
    finish the job and `refresh` completes the record.
    """
    if not wait and settings.eager:
        raise ValueError("not waiting needs a broker: in embedded mode the job runs in this process")
    app_module.configure(settings)
    job_id = jobs.new_job_id()
    graph = jobspecs.build(job_id, kind, spec)  # checks every parameter: bad input stops here
    check_broker(settings)
    store = executor.get_store()  # a bad FMGRASP_STORE stops here too, before any record
    record = jobs.create_job(settings.jobs_dir, kind, spec, settings.broker_url, job_id=job_id,
                             nodes=[{"id": n.id, "stage": n.stage, "key": n.key} for n in graph.nodes.values()])
    store.sweep()  # what killed writers left behind (hours-old temporaries only)
    if settings.eager:
        # the job runs in this process: say which, so `status` can tell a job that is
        # still running from one whose process died (its finished stages stay cached)
        record = jobs.write_job(settings.jobs_dir, {**record, "status": "running", "pid": os.getpid(),
                                                    "host": socket.gethostname()})
        try:
            results = executor.run_embedded(graph, progress)
        except KeyboardInterrupt as e:
            _failed(settings, record, e)
            raise JobInterrupted(record["job_id"], stop_reason(e)) from None
        except BaseException as e:
            _failed(settings, record, e)
            raise
        return jobs.write_job(settings.jobs_dir, {**record, "status": "done",
                                                  "result": executor.job_result(graph, results)})
    try:
        graph_key = executor.store_graph(store, graph)
        # the record names the graph before anything is published, so a submitter that
        # dies right after publishing still leaves a record `refresh` can complete
        record = jobs.write_job(settings.jobs_dir, {**record, "status": "running", "graph": graph_key,
                                                    "broker": redact(settings.broker_url)})
        for node in graph.roots():
            executor.publish(node, graph_key)
    except BaseException as e:
        _failed(settings, record, e)
        raise
    if not wait:
        return record
    try:
        results = executor.wait(graph, app_module.app, progress=progress, timeout=timeout, store=store,
                                graph_key=graph_key)
    except KeyboardInterrupt as e:
        raise JobDetached(record["job_id"], stop_reason(e)) from None
    except TimeoutError as e:
        raise JobDetached(record["job_id"], str(e) or "timed out") from None
    except executor.NodeFailed as e:
        _failed(settings, record, e.error if isinstance(e.error, PipelineError) else e)
        raise e.error if isinstance(e.error, PipelineError) else e
    except BaseException as e:
        # a client-side error (the backend went away, ...) says nothing about the job:
        # the record stays running and `status` completes it from the workers' results
        raise JobDetached(record["job_id"], f"{type(e).__name__}: {e}") from None
    return jobs.write_job(settings.jobs_dir, {**record, "status": "done",
                                              "result": executor.job_result(graph, results)})


def _graph_of(settings: Settings, record: dict):
    return executor.load_graph(executor.get_store(), record["graph"])[0]


def refresh(settings: Settings, record: dict[str, Any]) -> dict[str, Any]:
    """Complete a record whose submitter died: from the result backend (broker mode), or
    as failed when the process that ran an embedded job is gone."""
    if record["status"] in ("done", "failed"):
        return record
    if record.get("mode") == "embedded":
        if record.get("host") == socket.gethostname() and record.get("pid") and not _alive(record["pid"]):
            # read again: the job may have finished (and its process exited) since the caller read it
            record = jobs.read_job(settings.jobs_dir, record["job_id"])
            if record["status"] in ("done", "failed"):
                return record
            return jobs.write_job(settings.jobs_dir, {
                **record, "status": "failed",
                "error": f"interrupted: the process that ran it (pid {record['pid']}) ended; "
                         "run the command again, finished stages come from the cache"})
        return record
    if settings.eager:
        return {**record, "hint": f"it runs through a broker ({record.get('broker', '?')}): "
                                  "pass --broker URL or set FMGRASP_BROKER_URL to follow it"}
    if not record.get("graph"):
        return record
    app_module.configure(settings)
    check_broker(settings)
    store = executor.get_store()
    graph = _graph_of(settings, record)
    done, failed = executor.poll(graph, app_module.app, set(graph.nodes))
    if failed is not None:
        key, exc = failed
        return jobs.write_job(settings.jobs_dir, {
            **record, "status": "failed", "error": f"{graph.nodes[key].stage}: {type(exc).__name__}: {exc}"})
    unfinished = set(graph.nodes) - set(done)
    if unfinished and all(store.exists(k) for k in unfinished):  # finished; the backend forgot some results
        done |= {k: executor.local_result(store, graph.nodes[k]) for k in unfinished}
        unfinished = set()
    if not unfinished:
        return jobs.write_job(settings.jobs_dir, {**record, "status": "done",
                                                  "result": executor.job_result(graph, done)})
    progress = {"done": len(done), "total": len(graph.nodes),
                "stages_done": [graph.nodes[k].stage for k in graph.nodes if k in done]}
    if executor.lost(graph, unfinished):
        return {**record, "status": "lost", "progress": progress,
                "error": f"no worker has its remaining {len(unfinished)} stage(s) and none is queued (the broker "
                         f"restarted?): `fmgrasp resume {record['job_id']}` publishes them again; finished stages "
                         "come from the cache"}
    waiting = executor.none_running(graph, unfinished)
    if waiting is not None:  # "running" is the record's word; say that nothing runs yet
        progress["running"] = 0
        return {**record, "progress": progress,
                "hint": f"none of its stages is running: {waiting[0]} wait in queue {waiting[1]!r}; "
                        f"{executor.NO_WORKER})"}
    return {**record, "progress": progress}


def resume(settings: Settings, record: dict[str, Any]) -> dict[str, Any]:
    """Publish again what a broker job has left undone (its finished stages are in the
    store): after a broker restart, or when its workers died. Embedded jobs are resumed by
    running their command again."""
    if record.get("mode") != "broker" or not record.get("graph"):
        raise InvalidInputError(f"job {record['job_id']} ran embedded: run its command again; finished stages "
                                "come from the cache")
    if settings.eager:
        raise BrokerUnavailableError(f"job {record['job_id']} runs through a broker ({record.get('broker', '?')}): "
                                     "pass --broker URL or set FMGRASP_BROKER_URL")
    app_module.configure(settings)
    check_broker(settings)
    store = executor.get_store()
    graph = _graph_of(settings, record)
    published = executor.resume(store, graph, record["graph"])
    return jobs.write_job(settings.jobs_dir, {**record, "status": "running", "error": None,
                                              "resumed": len(published)})


def follow(settings: Settings, record: dict[str, Any], progress: ProgressFn, *, interval: float = 0.5,
           timeout: float | None = None) -> dict[str, Any]:
    """Report a broker job's nodes as they finish, until it is done or failed."""
    if record["status"] in ("done", "failed") or record.get("mode") != "broker" or settings.eager:
        return refresh(settings, record)
    app_module.configure(settings)
    check_broker(settings)
    graph = _graph_of(settings, record)
    try:
        results = executor.wait(graph, app_module.app, progress=progress, timeout=timeout, interval=interval,
                                store=executor.get_store(), graph_key=record["graph"])
    except KeyboardInterrupt as e:
        raise JobDetached(record["job_id"], stop_reason(e)) from None
    except TimeoutError as e:
        raise JobDetached(record["job_id"], str(e) or "timed out") from None
    except executor.NodeFailed:
        return refresh(settings, record)
    return jobs.write_job(settings.jobs_dir, {**record, "status": "done",
                                              "result": executor.job_result(graph, results)})


def _alive(pid: int) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True

