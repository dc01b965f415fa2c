"""A job as a graph of nodes whose keys are all known before anything runs
(docs/architecture.md, "Service").

A node is (stage, resolved parameters, input keys): its output key follows from those
alone (`Stage.key`), so the submitter derives every key of a job up front, nodes with
equal keys are one node (the source mesh that every trial shares is computed once), and
each task gets its input keys in its message instead of reading them out of another
task's result. A node may serve several contexts (e.g. one ground-truth target mesh for
three trials); it logs under each.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass, field
from typing import Any, Mapping

from pipeline.errors import InvalidInputError
from workers.artifacts import canonical_json

# Task ids are uuid5(job namespace, key): the same node of the same job always has the
# same id, so a node published twice is one result in the backend.
_NAMESPACE = uuid.UUID("6f1c9a52-3c1e-4d8e-9f77-2b0f6e1d4a10")


@dataclass
class Node:
    stage: str
    params: dict[str, Any]
    inputs: dict[str, str | list[str]]
    key: str
    id: str
    contexts: list[dict[str, Any]] = field(default_factory=list)

    def input_keys(self) -> list[str]:
        out: list[str] = []
        for v in self.inputs.values():
            out.extend(v if isinstance(v, list) else [v])
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"stage": self.stage, "params": self.params, "inputs": self.inputs, "key": self.key, "id": self.id,
                "contexts": self.contexts}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Node":
        return cls(d["stage"], dict(d["params"]), dict(d["inputs"]), d["key"], d["id"], list(d["contexts"]))


class Graph:
    """The nodes of one job in a topological order (a node's inputs are added before it),
    and the named outputs a command prints."""

    def __init__(self, job_id: str, kind: str):
        self.job_id, self.kind = job_id, kind
        self.nodes: dict[str, Node] = {}
        self.outputs: dict[str, Any] = {}
        self._slots: dict[str, int] = {}

    def next_slot(self, view: str) -> int:
        """The next free row of one view of the recording's layout (docs/architecture.md,
        "Recordings")."""
        self._slots[view] = self._slots.get(view, -1) + 1
        return self._slots[view]

    def add(self, stage_name: str, params: Mapping[str, Any] | Any, inputs: Mapping[str, Any] | None = None,
            context: Mapping[str, Any] | None = None) -> str:
        """Add a node (or a context to an equal one); returns its key. Parameters are
        checked here, by the stage's own Params, before anything is submitted."""
        from workers.stages import STAGES

        stage = STAGES[stage_name]
        p = stage.resolve(params)
        keys = stage.check_inputs({k: v for k, v in (inputs or {}).items() if v is not None})
        for k in (x for v in keys.values() for x in (v if isinstance(v, list) else [v])):
            if k not in self.nodes:
                raise InvalidInputError(f"stage {stage_name}: input {k[:12]}… is not a node of this job")
        key = stage.key(p, keys)
        ctx = {"job_id": self.job_id, **(context or {})}
        node = self.nodes.get(key)
        if node is None:
            node = Node(stage_name, p.to_dict(), keys, key, str(uuid.uuid5(_NAMESPACE, f"{self.job_id}:{key}")))
            self.nodes[key] = node
        if ctx not in node.contexts:
            node.contexts.append(ctx)
        return key

    def dependents(self) -> dict[str, list[str]]:
        """key -> the keys of the nodes that take it as an input."""
        out: dict[str, list[str]] = {k: [] for k in self.nodes}
        for node in self.nodes.values():
            for k in dict.fromkeys(node.input_keys()):
                out[k].append(node.key)
        return out

    def roots(self) -> list[Node]:
        return [n for n in self.nodes.values() if not n.inputs]

    def to_dict(self) -> dict[str, Any]:
        return {"job_id": self.job_id, "kind": self.kind, "nodes": [n.to_dict() for n in self.nodes.values()],
                "outputs": self.outputs}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Graph":
        g = cls(d["job_id"], d["kind"])
        for nd in d["nodes"]:
            node = Node.from_dict(nd)
            g.nodes[node.key] = node
        g.outputs = dict(d.get("outputs", {}))
        return g

    def digest(self) -> str:
        """The graph's own content key (it is stored as an artifact that workers read)."""
        import hashlib

        return hashlib.sha256(canonical_json(self.to_dict()).encode()).hexdigest()
