"""One Celery task per stage, derived from the stage declarations (docs/architecture.md, "Stages").

Every task has the same body (`workers.contract.run`): check the message, derive the
key, compute only on a cache miss, log to the job's recording under every context the
node serves, return a small JSON result; then, on a worker, publish the job's nodes
that now have all their inputs (`workers.executor.publish_ready`).
"""

from __future__ import annotations

import logging
from contextlib import nullcontext
from typing import Any

from celery.signals import worker_ready, worker_shutdown

from pipeline.errors import InvalidInputError
from workers import contract, executor, liveness, threads
from workers.app import app
from workers.recording import stage_recording
from workers.settings import load_settings
from workers.stages import STAGES

log = logging.getLogger(__name__)


def _record(stage, artifact, inputs, ctx, hit: bool) -> None:
    with stage_recording(load_settings().recordings_dir, ctx.job_id, stage.name, ctx.part) as rec:
        stage.log(rec, artifact, inputs, ctx, hit)


def _make_task(stage: contract.Stage):
    soft, hard = stage.limits

    def run_node(self, *, params: Any = None, inputs: Any = None, contexts: Any = None, key: Any = None,
                 graph: Any = None) -> dict:
        if not isinstance(contexts, list) or not contexts:
            raise InvalidInputError(f"task {stage.task_name}: contexts must be a non-empty list")
        if graph is not None and not isinstance(graph, str):
            raise InvalidInputError(f"task {stage.task_name}: graph must be an artifact key")
        eager = bool(getattr(self.request, "is_eager", False))
        client, queue = (None, None) if eager else executor.liveness_client()
        if not eager and self.request.id:
            # published twice (two inputs finished at once, or recovered): the first run's result stands
            previous = self.AsyncResult(self.request.id)
            try:
                finished = previous.state == "SUCCESS" and isinstance(previous.result, dict)
                if finished and client is not None:
                    liveness.done(client, queue, self.request.id)
            except executor.broker_errors() as e:
                finished = False  # the backend does not answer: compute (a cache hit if it ran)
                log.warning("task %s: the result backend does not answer (%s); running it", self.request.id, e)
            if finished:
                return previous.result
        if not eager:
            threads.one_open3d_thread()  # a worker process holds one core (workers/threads.py)
        beating = liveness.heartbeat(client, queue, self.request.id) if client is not None else nullcontext()
        with beating:
            store = executor.get_store()
            result = contract.run(stage, store, params, inputs if inputs is not None else {},
                                  [contract.Context.from_dict(c) for c in contexts], expected_key=key,
                                  recordings=_record)
            if graph is not None and not eager:
                try:
                    executor.publish_ready(store, graph, result["key"])
                except executor.broker_errors() as e:
                    # The artifact is stored; failing the task now would fail the job for
                    # an outage. What was not published, a waiting submitter publishes again
                    # when the broker is back, or `fmgrasp resume` (docs/architecture.md, "Service").
                    log.warning("task %s: the broker does not answer, next stages not published (%s)",
                                self.request.id, e)
        return result

    run_node.__name__ = run_node.__qualname__ = f"run_{stage.name}"
    run_node.__doc__ = f"Run one `{stage.name}` node of a job (workers/stages/{stage.name}.py)."
    return app.task(bind=True, name=stage.task_name, soft_time_limit=soft, time_limit=hard)(run_node)


TASKS = {name: _make_task(stage) for name, stage in STAGES.items()}


@app.task(name="fmgrasp.noop")
def noop(value: Any = None) -> Any:
    """Return `value`: `fmgrasp bench scale` times the queue's own round trip with it."""
    return value


_monitor: liveness.Monitor | None = None


@worker_ready.connect
def _start_recovery(**_):
    """Every worker's main process clears what killed writers left in the store and the
    recordings, and watches for tasks lost with another worker (workers.liveness)."""
    global _monitor
    from workers import recording

    executor.get_store().sweep()
    recording.sweep(load_settings().recordings_dir)
    client, queue = executor.liveness_client()
    if client is None:
        return

    def republish(stage: str, kwargs: dict, task_id: str) -> None:
        TASKS[stage].apply_async(kwargs=kwargs, task_id=task_id)

    def finished(task_id: str) -> bool:
        return app.AsyncResult(task_id).state in ("SUCCESS", "FAILURE", "REVOKED")

    _monitor = liveness.Monitor(client, queue, republish, finished)
    try:
        _monitor.scan()  # what a worker that died before this one started left behind
    except Exception as e:  # noqa: BLE001 - the loop tries again
        import logging

        log.warning("recovery scan: %s", e)
    _monitor.start()


@worker_shutdown.connect
def _stop_recovery(**_):
    if _monitor is not None:
        _monitor.stop()
