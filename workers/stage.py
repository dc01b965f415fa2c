"""What every task shares: the store, cache lookups, the result shape, recording names.

A task's result is small JSON: `{"stage", "key", "cache_hit", "seconds", "summary",
"trace"}`, where `trace` lists the upstream results in order (so the CLI can report every
stage of a chain from the last one).
"""

from __future__ import annotations

import logging
import time
from typing import Any, Callable, Mapping

import numpy as np

from workers import entities
from workers.artifacts import Artifact, ArtifactStore, CorruptArtifactError, LocalStore, artifact_key
from workers.settings import load_settings
from workers.versions import environment_versions

log = logging.getLogger(__name__)

Compute = Callable[[], tuple[dict[str, np.ndarray], dict[str, Any]]]


def get_store() -> ArtifactStore:
    return LocalStore(load_settings().artifacts_dir)


def cached(
    store: ArtifactStore,
    stage: str,
    version: int,
    params: Mapping[str, Any],
    inputs: Mapping[str, str],
    compute: Compute,
) -> tuple[Artifact, bool]:
    """The stage's artifact and whether it came from the cache.

    A damaged artifact is deleted and recomputed, never returned.
    """
    key = artifact_key(stage, version, params, inputs, environment_versions())
    if store.exists(key):
        try:
            return store.get(key), True
        except CorruptArtifactError as e:
            log.warning("%s; recomputing", e)
            store.delete(key)
    arrays, meta = compute()
    return store.put(key, stage, arrays, meta), False


def result(stage: str, artifact: Artifact, hit: bool, t0: float, summary: dict, upstream: list[dict]) -> dict:
    trace: list[dict] = []
    seen: set[str] = set()
    for u in upstream:
        for r in [*u.get("trace", []), {k: v for k, v in u.items() if k != "trace"}]:
            if r["key"] not in seen:  # two branches may share an upstream stage
                seen.add(r["key"])
                trace.append(r)
    return {
        "stage": stage,
        "key": artifact.key,
        "cache_hit": hit,
        "seconds": round(time.perf_counter() - t0, 4),
        "summary": summary,
        "trace": trace,
    }


def role_path(ctx: Mapping[str, Any]) -> str:
    """The entity path prefix of the shape a task works on (`source`, `target/d3/t1`)."""
    return entities.role(ctx.get("role", "source"), ctx.get("deformation", 0), ctx.get("trial", 0))


def recording_part(ctx: Mapping[str, Any]) -> str:
    """The shape part of a recording file name (`source`, `target-d3-t1`)."""
    if ctx.get("role", "source") == "source":
        return "source"
    return f"target-d{int(ctx.get('deformation', 0))}-t{int(ctx.get('trial', 0))}"


def recordings_dir():
    return load_settings().recordings_dir


# Soft/hard time limits (seconds) per stage; the broker's visibility timeout follows the
# longest (workers.app).
LIMITS = {
    "object_mesh": (300, 360),
    "convex_parts": (600, 660),
    "scan": (600, 660),
    "mesh": (600, 660),
    "segment": (120, 180),
    "basis": (300, 360),
    "match": (900, 960),
    "match_eval": (600, 660),
}


def task_options(stage: str) -> dict:
    """The `@app.task` options of a stage: its explicit name and time limits."""
    soft, hard = LIMITS[stage]
    return {"name": f"fmgrasp.{stage}", "soft_time_limit": soft, "time_limit": hard}


def json_safe(value: Any) -> Any:
    """numpy scalars and arrays inside dicts/lists → plain JSON values."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value
