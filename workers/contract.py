"""The stage contract: one declaration per stage, everything else derived from it
(docs/architecture.md, "Stages").

A `Stage` says what the stage is called, its adapter's VERSION, its parameters (a
`pipeline.params.Params` dataclass: defaults, validation, the resolved values that enter
the key), its named and typed inputs (artifact kinds other stages produce), what it
produces, how it computes (calling its pure `pipeline` function), what it summarizes,
what it logs to Rerun, and its time limits. From that:

- the cache key (`key`): stage name and VERSION, resolved parameters, input keys, the
  VERSIONs of every `pipeline` module the declaring module imports (derived by
  `workers.versions`) and the library versions;
- the Celery task (`workers.tasks`), its name `fmgrasp.<stage>` and its limits;
- the limits table and the broker's visibility timeout (`workers.app`);
- the graph wiring (`workers.graph`): a node is (stage, parameters, input keys), so a
  whole job's keys are known before anything runs.

Adding a stage = its `pipeline` module + a declaration in `workers/stages/` + its tests.
"""

from __future__ import annotations

import logging
import re
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Mapping

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.params import Params
from pipeline.types import json_safe
from workers.artifacts import (Artifact, ArtifactStore, CorruptArtifactError, InvalidKeyError, artifact_key,
                               validate_key)
from workers.versions import code_versions, environment_versions

if TYPE_CHECKING:  # rerun loads in the tasks that log, not in every CLI command
    import rerun as rr

log = logging.getLogger(__name__)

_CONTEXT_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_-]{0,63}$")

Arrays = dict[str, np.ndarray]
Compute = Callable[["Inputs", Any], tuple[Arrays, dict]]
Summarize = Callable[[Artifact, "Inputs", Any], dict]
LogFn = Callable[["rr.RecordingStream", Artifact, "Inputs", "Context"], None]


@dataclass(frozen=True)
class Input:
    """A named input: the artifact kind it takes; `many` = a list of keys; `optional` =
    may be left out (e.g. the bases of a match whose method is not "fm")."""

    kind: str
    many: bool = False
    optional: bool = False


@dataclass(frozen=True)
class Stage:
    name: str
    version: int
    params: type[Params]
    inputs: Mapping[str, Input]
    produces: str
    compute: Compute
    summarize: Summarize
    log: LogFn | None = None
    limits: tuple[int, int] = (600, 660)
    #: the module that declares the stage: its pipeline imports decide the code versions
    module: str = field(default="")

    def __post_init__(self):
        if not self.module:
            object.__setattr__(self, "module", self.compute.__module__)
        soft, hard = self.limits
        if not 0 < soft < hard:
            raise ValueError(f"stage {self.name}: soft limit must be below the hard one")

    @property
    def task_name(self) -> str:
        return f"fmgrasp.{self.name}"

    def versions(self) -> dict[str, Any]:
        """Everything versioned that enters this stage's keys besides its own VERSION."""
        return {"code": code_versions(self.module), "libraries": environment_versions()}

    def check_inputs(self, input_keys: Mapping[str, Any]) -> dict[str, str | list[str]]:
        """The input keys, checked against the declaration (names, key syntax, lists)."""
        if not isinstance(input_keys, Mapping):
            raise InvalidInputError(f"stage {self.name}: inputs must be a mapping of name to key")
        unknown = set(input_keys) - set(self.inputs)
        if unknown:
            raise InvalidInputError(f"stage {self.name}: unknown input(s) {', '.join(sorted(unknown))}; "
                                    f"declared: {', '.join(self.inputs) or '(none)'}")
        out: dict[str, str | list[str]] = {}
        for name, spec in self.inputs.items():
            if name not in input_keys:
                if not spec.optional:
                    raise InvalidInputError(f"stage {self.name}: input {name!r} is missing")
                continue
            value = input_keys[name]
            if spec.many and not isinstance(value, (list, tuple)):
                raise InvalidInputError(f"stage {self.name}: input {name!r} takes a list of keys")
            try:
                out[name] = [validate_key(k) for k in value] if spec.many else validate_key(value)
            except InvalidKeyError as e:
                raise InvalidInputError(f"stage {self.name}: input {name!r}: {e}") from None
        return out

    def resolve(self, params: Mapping[str, Any] | Params | None) -> Params:
        """The stage's Params from a dict (checked; unknown names refused) or as given."""
        if isinstance(params, self.params):
            return params
        if params is not None and not isinstance(params, Mapping):
            raise InvalidInputError(f"stage {self.name}: parameters must be a mapping, got {type(params).__name__}")
        return self.params.from_dict(params or {})

    def key(self, params: Params, input_keys: Mapping[str, str | list[str]]) -> str:
        return artifact_key(self.name, self.version, params.to_dict(), dict(input_keys), self.versions())


class Inputs:
    """A stage's input artifacts, read from the store on first use (a cache hit that does
    not need them reads nothing)."""

    def __init__(self, store: ArtifactStore, stage: Stage, keys: Mapping[str, str | list[str]]):
        self._store, self._stage, self.keys = store, stage, dict(keys)
        self._loaded: dict[str, Any] = {}

    def __contains__(self, name: str) -> bool:
        return name in self.keys

    def __getitem__(self, name: str):
        if name not in self._loaded:
            if name not in self.keys:
                raise KeyError(f"stage {self._stage.name} has no input {name!r}")
            spec = self._stage.inputs[name]
            keys = self.keys[name]
            self._loaded[name] = [self._get(name, k, spec) for k in keys] if spec.many else self._get(name, keys, spec)
        return self._loaded[name]

    def get(self, name: str, default=None):
        return self[name] if name in self.keys else default

    def true_object(self, name: str, deformation: int, digest: str | None = None):
        """The true object behind a shape (evaluation and simulation read it): the
        dataset's, or an imported one from this store by its digest
        (workers.userobjects)."""
        from workers import userobjects

        return userobjects.instance(self._store, name, deformation, digest)

    def has_truth(self, digest: str | None) -> bool:
        """Whether the shape's vertices correspond to the model's (always for the dataset)."""
        from workers import userobjects

        return userobjects.has_truth(self._store, digest)

    def _get(self, name: str, key: str, spec: Input) -> Artifact:
        from workers.stages import STAGES

        try:
            artifact = self._store.get(key)
        except KeyError:
            raise MissingInputError(
                f"stage {self._stage.name}: input {name!r} ({key[:12]}…) is not in the store; the worker and "
                "the submitter must share one store (FMGRASP_HOME), and the store must not be cleared under "
                "a running job") from None
        produced = STAGES[artifact.stage].produces if artifact.stage in STAGES else artifact.stage
        if produced != spec.kind:
            raise InvalidInputError(f"stage {self._stage.name}: input {name!r} must be a {spec.kind} artifact, "
                                    f"got a {produced} ({artifact.stage})")
        return artifact


class MissingInputError(InvalidInputError):
    """An input artifact the graph promised is not in the store."""


@dataclass(frozen=True)
class Context:
    """Where a node's output shows in a job: the job id, the shape's role (`source`,
    `target`, `job`), its deformation and trial, the method, the object (only in jobs over
    several objects) and its row in the recording's layout (`slot`). JSON in and out."""

    job_id: str
    role: str = "source"
    deformation: int = 0
    trial: int = 0
    method: str | None = None
    object: str | None = None
    slot: int = 0

    _FIELDS = ("job_id", "role", "deformation", "trial", "method", "object", "slot")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Context":
        from workers.jobs import validate_job_id

        if not isinstance(d, Mapping):
            raise InvalidInputError("a task context must be a mapping")
        unknown = set(d) - set(cls._FIELDS)
        if unknown:
            raise InvalidInputError(f"unknown context field(s) {', '.join(sorted(unknown))}")
        role = d.get("role", "source")
        if role not in ("source", "target", "job"):
            raise InvalidInputError(f"context role must be source, target or job, got {role!r}")
        numbers = {name: d.get(name, 0) for name in ("deformation", "trial", "slot")}
        for name, v in numbers.items():
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 100_000:
                raise InvalidInputError(f"context {name} must be a small non-negative integer, got {v!r}")
        names = {name: d.get(name) for name in ("method", "object")}
        for name, v in names.items():
            # a name: it becomes part of entity paths ("teddy-b", a variant, has a hyphen)
            if v is not None and (not isinstance(v, str) or not _CONTEXT_NAME.match(v)):
                raise InvalidInputError(f"context {name} must be a name, got {v!r}")
        try:
            job_id = validate_job_id(d.get("job_id"))
        except ValueError as e:
            raise InvalidInputError(str(e)) from None
        return cls(job_id, role, numbers["deformation"], numbers["trial"], names["method"], names["object"],
                   numbers["slot"])

    def to_dict(self) -> dict[str, Any]:
        out = {"job_id": self.job_id, "role": self.role, "deformation": self.deformation, "trial": self.trial,
               "slot": self.slot}
        out |= {k: getattr(self, k) for k in ("method", "object") if getattr(self, k)}
        return out

    @property
    def part(self) -> str:
        """The shape part of a recording file name: `source`, `target-d3-t1`, `fm-d3-t1`
        (a method's work on one target), `job` (with `-<object>` in multi-object jobs)."""
        obj = f"-{self.object}" if self.object else ""
        if self.role in ("source", "job"):
            return f"{self.role}{obj}"
        return f"{self.method or 'target'}{obj}-d{self.deformation}-t{self.trial}"


def cached(store: ArtifactStore, stage: Stage, key: str, compute: Callable[[], tuple[Arrays, dict]]) -> tuple[Artifact, bool]:
    """The stage's artifact under `key` and whether it came from the cache.

    A damaged artifact is deleted and recomputed, never returned. Two processes that miss
    the same key at once do not both compute it: the store's per-key lock lets one compute
    while the other waits and then reads its artifact (a lock dies with its holder).
    """
    hit = _cached(store, key)
    if hit is not None:
        return hit, True
    with store.computing(key):
        hit = _cached(store, key)  # computed by whoever held the lock before us
        if hit is not None:
            return hit, True
        arrays, meta = compute()
        return store.put(key, stage.name, arrays, meta), False


def _cached(store: ArtifactStore, key: str) -> Artifact | None:
    if store.exists(key):
        try:
            return store.get(key)
        except CorruptArtifactError as e:
            log.warning("%s; recomputing", e)
            store.delete(key)
    return None


def run(stage: Stage, store: ArtifactStore, params: Mapping[str, Any], input_keys: Mapping[str, Any],
        contexts: list[Context], *, expected_key: str | None = None, recordings=None) -> dict[str, Any]:
    """Run one node: check, key, compute on a miss, log under every context, summarize.

    `expected_key` is the key the submitter derived; a different one here means the
    worker runs other code (or other library versions) than the submitter, and the
    job's downstream keys would not match: refused with a message.
    Returns {"stage", "key", "cache_hit", "seconds", "summary"}.
    """
    t0 = time.perf_counter()
    p = stage.resolve(params)
    keys = stage.check_inputs(input_keys)
    key = stage.key(p, keys)
    if expected_key is not None and key != expected_key:
        raise InvalidInputError(
            f"stage {stage.name}: this worker derives key {key[:12]}… where the submitter derived "
            f"{str(expected_key)[:12]}…: worker and submitter run different fmgrasp or library versions")
    inputs = Inputs(store, stage, keys)
    artifact, hit = cached(store, stage, key, lambda: stage.compute(inputs, p))
    if stage.log is not None and recordings is not None:
        for ctx in contexts:
            recordings(stage, artifact, inputs, ctx, hit)
    summary = stage.summarize(artifact, inputs, p)
    return {"stage": stage.name, "key": key, "cache_hit": hit, "seconds": round(time.perf_counter() - t0, 4),
            "summary": json_safe(summary)}
