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

from workers.artifacts import ArtifactStore, LocalStore, StoreError
from workers.graph import Graph, Node
from workers.settings import load_settings

log = logging.getLogger(__name__)

ProgressFn = Callable[[dict], None]


def get_store() -> ArtifactStore:
    return LocalStore(load_settings().artifacts_dir)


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


def run_embedded(graph: Graph, progress: ProgressFn | None = None) -> dict[str, dict]:
    """Every node in order, in this process (Celery eager mode); key -> result."""
    results: dict[str, dict] = {}
    for node in graph.nodes.values():
        r = _task(node).apply(kwargs=message(node, None), task_id=node.id).get()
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
def _graph(root: str, key: str) -> tuple[Graph, dict[str, list[str]]]:
    g = Graph.from_dict(LocalStore(root).get(key).meta)
    return g, g.dependents()


def load_graph(store: ArtifactStore, key: str) -> tuple[Graph, dict[str, list[str]]]:
    """(graph, dependents) of a stored graph; cached per process (graphs never change)."""
    return _graph(str(getattr(store, "root", "")), key)


def publish(node: Node, graph_key: str) -> None:
    _task(node).apply_async(kwargs=message(node, graph_key), task_id=node.id)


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


def wait(graph: Graph, app, *, progress: ProgressFn | None = None, timeout: float | None = None,
         interval: float = 0.25) -> dict[str, dict]:
    """Poll until every node has its result; report each as it lands. Raises NodeFailed
    for a failed node, TimeoutError when `timeout` passes."""
    pending = set(graph.nodes)
    results: dict[str, dict] = {}
    deadline = None if timeout is None else time.monotonic() + timeout
    while pending:
        done, failed = poll(graph, app, pending)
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
            raise TimeoutError(f"job did not finish within {timeout:.0f} s; it goes on in the workers")
        time.sleep(interval)
    return results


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
