"""Running a job's graph: in this process (embedded), or on workers through the broker
(docs/architecture.md, "Service").

On workers there is no central scheduler and no Celery chord: the submitter publishes the
nodes without inputs; every task, once its artifact is stored, publishes the nodes that
take it and now have all their inputs in the store. The store is the join state, so no
completion is ever lost (whichever of two parents finishes last sees both artifacts); at
worst a node is published twice, and its second run returns the first's result (same
task id). The graph itself is a small artifact in the store, so every worker that shares
the store can read it.
"""

from __future__ import annotations

import functools
import logging
import time
from typing import Any, Callable

from pipeline.errors import PipelineError
from workers.artifacts import ArtifactStore, StoreError, open_store, store_at
from workers.graph import Graph, Node
from workers.settings import load_settings

log = logging.getLogger(__name__)

ProgressFn = Callable[[dict], None]


def get_store() -> ArtifactStore:
    return open_store(load_settings())


def message(node: Node, graph_key: str | None) -> dict[str, Any]:
    """The keyword arguments of a node's task: JSON, keys only, no arrays."""
    return {"params": node.params, "inputs": node.inputs, "contexts": node.contexts, "key": node.key,
            "graph": graph_key}


def _task(node: Node):
    from workers.tasks import TASKS

    return TASKS[node.stage]


def node_result(node: Node, result: dict) -> dict:
    """A task's result with the node's contexts (without the job id), for reports."""
    return {**result, "contexts": [{k: v for k, v in c.items() if k != "job_id"} for c in node.contexts]}


#: A stop this process was asked for (`request_stop`, from a signal handler), until the
#: command that installed the handler clears it. Raised where it lands, and raised again at
#: the next node or poll (`raise_pending_stop`): a library that swallows a
#: KeyboardInterrupt - trimesh wraps its optional imports in `except BaseException` - must
#: not make a SIGTERM vanish (it did, once in a few dozen runs of the SIGTERM test).
_pending_stop: type[KeyboardInterrupt] | None = None


def request_stop(kind: type[KeyboardInterrupt]) -> None:
    """Remember a stop of `kind` and raise it (a signal handler's body)."""
    global _pending_stop
    _pending_stop = kind
    raise kind()


def clear_stop() -> None:
    global _pending_stop
    _pending_stop = None


def raise_pending_stop() -> None:
    if _pending_stop is not None:
        raise _pending_stop()


def run_embedded(graph: Graph, progress: ProgressFn | None = None) -> dict[str, dict]:
    """Every node in order, in this process (Celery eager mode); key -> result."""
    results: dict[str, dict] = {}
    for node in graph.nodes.values():
        raise_pending_stop()
        try:
            r = _task(node).apply(kwargs=message(node, None), task_id=node.id).get()
        except Exception as e:
            # a stop swallowed inside the node can make it fail instead (trimesh, stopped mid-
            # import, kept an ExceptionWrapper for a class and then raised a TypeError on it):
            # the stop is what happened
            if _pending_stop is not None:
                raise _pending_stop() from e
            if isinstance(e, PipelineError):
                raise  # bad input or setup: the message is the user's
            # a crash (a bug): named with its stage, as a worker's failure is (NodeFailed)
            raise NodeFailed(node.stage, e) from e
        results[node.key] = node_result(node, r)
        if progress is not None:
            progress(results[node.key])
    return results


def run_node(stage: str, params: dict | None = None, inputs: dict | None = None,
             context: dict | None = None) -> dict:
    """One stage in this process through its Celery task (eager mode), outside any job
    graph: for tests and notebooks. `context` needs a "job_id" (the recordings' job)."""
    from workers.tasks import TASKS

    return TASKS[stage].apply(kwargs={"params": params or {}, "inputs": inputs or {},
                                      "contexts": [dict(context or {})], "key": None}).get()


def artifact(stage: str, params: dict | None = None, inputs: dict | None = None):
    """A stage's artifact through the cache, computed here on a miss; nothing logged (for
    benchmarks, whose inputs come from the cache and whose timed part never does)."""
    from workers.contract import run
    from workers.stages import STAGES

    store = get_store()
    r = run(STAGES[stage], store, params or {}, inputs or {}, [], recordings=None)
    return store.get(r["key"])


def store_graph(store: ArtifactStore, graph: Graph) -> str:
    key = graph.digest()
    store.put(key, "graph", {}, graph.to_dict())
    return key


@functools.lru_cache(maxsize=32)
def _graph(location: str, key: str) -> tuple[Graph, dict[str, list[str]]]:
    g = Graph.from_dict(store_at(location).get(key).meta)
    return g, g.dependents()


def load_graph(store: ArtifactStore, key: str) -> tuple[Graph, dict[str, list[str]]]:
    """(graph, dependents) of a stored graph; cached per process (graphs never change)."""
    return _graph(store.location, key)


@functools.lru_cache(maxsize=4)
def _liveness(broker_url: str):
    from workers import liveness

    return liveness.client_for(broker_url)


def liveness_client():
    """(redis client, queue) of the configured broker for the liveness registry, or
    (None, queue) when the broker is not Redis (workers.liveness)."""
    from workers.app import app

    return _liveness(app.conf.broker_url or ""), app.conf.task_default_queue


def publish(node: Node, graph_key: str) -> None:
    """Send a node's task, registered first as pending (so a worker that dies with it
    does not lose it: workers.liveness)."""
    kwargs = message(node, graph_key)
    client, queue = liveness_client()
    if client is not None:
        from workers import liveness

        liveness.register(client, queue, node.id, node.stage, kwargs)
    _task(node).apply_async(kwargs=kwargs, task_id=node.id)


def resume(store: ArtifactStore, graph: Graph, graph_key: str) -> list[str]:
    """Publish again every node whose artifact is missing but whose inputs are all in the
    store: what a broker restart or a lost message left undone. Nodes already queued or
    running are published a second time, harmlessly (same task id; a finished one returns
    its result). Returns the keys published."""
    published = []
    for node in graph.nodes.values():
        if not store.exists(node.key) and all(store.exists(k) for k in node.input_keys()):
            publish(node, graph_key)
            published.append(node.key)
    return published


def submit(store: ArtifactStore, graph: Graph) -> str:
    """Store the graph and publish its roots; returns the graph's key."""
    key = store_graph(store, graph)
    for node in graph.roots():
        publish(node, key)
    return key


def publish_ready(store: ArtifactStore, graph_key: str, done_key: str) -> list[str]:
    """After node `done_key` stored its artifact: publish each node that takes it and
    now has every input in the store. Returns the keys published."""
    try:
        graph, dependents = load_graph(store, graph_key)
    except StoreError as e:
        log.error("graph %s of a finished task is unreadable (%s): its dependents are not published", graph_key, e)
        raise
    published = []
    for key in dependents.get(done_key, []):
        node = graph.nodes[key]
        if all(store.exists(k) for k in node.input_keys()):
            publish(node, graph_key)
            published.append(key)
    return published


def poll(graph: Graph, app, pending: set[str]) -> tuple[dict[str, dict], tuple[str, BaseException] | None]:
    """One look at the result backend for the `pending` node keys: (newly finished
    results by key, (key, exception) of a failed node or None)."""
    done: dict[str, dict] = {}
    for key in sorted(pending, key=list(graph.nodes).index):
        node = graph.nodes[key]
        r = app.AsyncResult(node.id)
        state = r.state
        if state == "SUCCESS":
            done[key] = node_result(node, r.result)
        elif state in ("FAILURE", "REVOKED"):
            exc = r.result if isinstance(r.result, BaseException) else RuntimeError(str(r.result))
            return done, (key, exc)
    return done, None


class NodeFailed(Exception):
    """A node of the job failed on a worker: `stage`, and the `error` it raised."""

    def __init__(self, stage: str, error: BaseException):
        super().__init__(f"stage {stage} failed: {type(error).__name__}: {error}")
        self.stage, self.error = stage, error


#: How long a waiting submitter rides out a broker that does not answer before it gives up
#: (the job is then "detached": `fmgrasp status` / `resume` take it from there).
OUTAGE_S = 120.0


def broker_errors() -> tuple[type[BaseException], ...]:
    """What a broker or result backend that does not answer raises: network errors only,
    not a disk's OSError, which a task must not mistake for an outage (it would then
    succeed without publishing, and the job wait)."""
    import kombu.exceptions
    import redis.exceptions

    return (ConnectionError, redis.exceptions.ConnectionError, redis.exceptions.TimeoutError,
            kombu.exceptions.OperationalError)


def connection_errors() -> tuple[type[BaseException], ...]:
    """What a waiting submitter rides out as an outage: `broker_errors` and any OSError
    or timeout on the way (the submitter only reads; waiting costs it nothing)."""
    return (*broker_errors(), OSError, TimeoutError)


def local_result(store: ArtifactStore, node: Node) -> dict:
    """A finished node's result derived from the store (its artifact exists) when the
    result backend no longer has it, e.g. after a broker restart."""
    from workers.contract import run
    from workers.stages import STAGES

    return node_result(node, run(STAGES[node.stage], store, node.params, node.inputs, [], recordings=None))


#: The longest pause between two polls of a waiting submitter: after `interval`, each
#: poll that finds nothing new waits 1.5x longer, up to this; a finished node resets it.
#: Polling a 700-node job's frontier every 0.25 s cost the submitter ~12 % of
#: one of the two cores the workers need (3.2 min of CPU in a 33-min cold Table I).
MAX_INTERVAL_S = 2.0


#: A waiting submitter that has seen no node finish for this long, and none of the
#: frontier's tasks running (no heartbeat) while some wait in the queue, says so once:
#: with a broker and no worker a command would otherwise print its header and then
#: nothing, for as long as the user waits.
STALL_S = 20.0


def none_running(graph: Graph, keys: set[str]) -> tuple[int, str] | None:
    """(how many of the nodes `keys` wait in the queue, the queue's name) where some wait
    and none of them runs (no heartbeat); None otherwise, and on a broker without a
    liveness registry (Redis only has one)."""
    client, queue = liveness_client()
    if client is None:
        return None
    from workers import liveness

    ids = {graph.nodes[k].id for k in keys}
    queued = ids & liveness.queued_ids(client, queue)
    if not queued or liveness.running(client, queue, ids):
        return None
    return len(queued), queue


#: what a job none of whose tasks runs is told (after the count and the queue; the
#: parenthesis is closed by the caller, which may add to it)
NO_WORKER = "no worker consumes that queue, or every worker is busy (`fmgrasp worker` starts one"


def _stalled(graph: Graph, frontier: set[str]) -> str | None:
    """The line a stalled wait prints (`STALL_S`), or None where a frontier task runs or
    none is queued."""
    waiting = none_running(graph, frontier)
    if waiting is None:
        return None
    return (f"{waiting[0]} task(s) of this job have waited {STALL_S:.0f} s or more in queue {waiting[1]!r} and none "
            f"is running: {NO_WORKER}; Ctrl-C leaves the job queued)")


def wait(graph: Graph, app, *, progress: ProgressFn | None = None, timeout: float | None = None,
         interval: float = 0.25, store: ArtifactStore | None = None, graph_key: str | None = None) -> dict[str, dict]:
    """Poll until every node has its result; report each as it lands. Raises NodeFailed
    for a failed node, TimeoutError when `timeout` passes. Polls every `interval` s while
    nodes are finishing, backing off to MAX_INTERVAL_S while none is.

    A broker that stops answering is waited for (up to OUTAGE_S); when it is back, what it
    may have lost is published again (`resume`) and nodes whose artifacts exist but whose
    results it forgot are read from the store."""
    pending = set(graph.nodes)
    results: dict[str, dict] = {}
    deadline = None if timeout is None else time.monotonic() + timeout
    outage_since, recovered = None, False
    errors = connection_errors()
    pause = interval
    last_done, stall_said = time.monotonic(), False
    while pending:
        # only nodes whose inputs have all finished can finish next: polling just those
        # keeps a 700-node job's submitter from competing with the workers for the CPU
        frontier = {k for k in pending if all(i in results for i in graph.nodes[k].input_keys())}
        try:
            done, failed = poll(graph, app, frontier)
            if recovered and store is not None:
                recovered = False
                if graph_key is not None:
                    republished = resume(store, graph, graph_key)
                    log.warning("the broker is back: %d node(s) published again", len(republished))
                for key in frontier - set(done):
                    if store.exists(key):
                        done[key] = local_result(store, graph.nodes[key])
        except errors as e:
            now = time.monotonic()
            if outage_since is None:
                outage_since = now
                log.warning("the broker does not answer (%s); waiting for it", e)
            if now - outage_since > OUTAGE_S:
                raise
            time.sleep(1.0)
            continue
        if outage_since is not None:
            outage_since, recovered = None, True
            continue
        for key, r in done.items():
            pending.discard(key)
            results[key] = r
            if progress is not None:
                progress(r)
        if failed is not None:
            raise NodeFailed(graph.nodes[failed[0]].stage, failed[1])
        if not pending:
            break
        if deadline is not None and time.monotonic() > deadline:
            raise TimeoutError(f"it did not finish within {timeout:.0f} s")
        if done:
            last_done, stall_said = time.monotonic(), False
        elif not stall_said and time.monotonic() - last_done > STALL_S:
            try:
                line = _stalled(graph, frontier)
            except Exception as e:  # noqa: BLE001 - advice only: it must never end the wait
                log.debug("the stall check failed: %s", e)
                line = None
            if line:
                log.warning("%s", line)
                stall_said = True  # once a stall
            else:
                last_done = time.monotonic()  # a task runs (or none is queued): look again later
        pause = interval if done else min(1.5 * pause, max(interval, MAX_INTERVAL_S))
        time.sleep(pause)
        raise_pending_stop()
    return results


def lost(graph: Graph, unfinished: set[str]) -> bool:
    """Whether none of the unfinished nodes is anywhere: not pending, alive or queued
    (the broker restarted and forgot them, or their workers all died long ago). A node
    whose artifact is cached counts too: its task, once a worker takes it, is what
    publishes the stages after it (a queued job whose roots an earlier job made was
    called lost)."""
    client, queue = liveness_client()
    if client is None:
        return False
    from workers import liveness

    return not liveness.any_known(client, queue, [graph.nodes[k].id for k in unfinished])


def job_result(graph: Graph, results: dict[str, dict]) -> dict[str, Any]:
    """What a command prints: its named outputs' results and every stage's headline."""
    def pick(v):
        return [results[k] for k in v] if isinstance(v, list) else results[v]

    return {
        "kind": graph.kind,
        "outputs": {name: pick(v) for name, v in graph.outputs.items()},
        "stages": [{k: results[key][k] for k in ("stage", "key", "cache_hit", "seconds", "contexts")}
                   for key in graph.nodes],
    }
