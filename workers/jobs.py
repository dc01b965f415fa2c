"""Job records: `jobs/<job_id>.json`, one per CLI job.

A record is written atomically (temporary file + rename) by the process that submitted
the job: at submission (`submitted`, with the Celery task id), and when the result
arrives (`done` or `failed`). If that process dies, `fmgrasp status` / `results` can
still ask the result backend for the task id and complete the record.
"""

from __future__ import annotations

import json
import re
import time
import uuid
from pathlib import Path
from typing import Any

from pipeline.atomicfile import write_replacing

_JOB_ID = re.compile(r"^[0-9a-f]{8}-[0-9a-f]{4}-4[0-9a-f]{3}-[89ab][0-9a-f]{3}-[0-9a-f]{12}$")

STATUSES = ("submitted", "running", "done", "failed")


class InvalidJobIdError(ValueError):
    pass


class UnknownJobError(LookupError):
    def __str__(self) -> str:
        return f"no job {self.args[0]}"


def new_job_id() -> str:
    return str(uuid.uuid4())


def validate_job_id(job_id: str) -> str:
    """The id in its canonical (lower-case) spelling; InvalidJobIdError unless a uuid4."""
    if isinstance(job_id, str):
        job_id = job_id.lower()  # a uuid is case-insensitive; some terminals and sheets upper-case it
    if not isinstance(job_id, str) or not _JOB_ID.match(job_id):
        raise InvalidJobIdError(f"invalid job id {job_id!r}: expected a uuid4 like 'a1b2c3d4-...'")
    return job_id


_PREFIX = re.compile(r"^[0-9a-f][0-9a-f-]{3,35}$")


def resolve_job_id(jobs_dir: Path, text: str) -> str:
    """A whole id, or the first 4 or more characters of one recorded under jobs_dir (as git
    takes a commit's): the whole id. InvalidJobIdError for neither, or a prefix that names
    several jobs; UnknownJobError for a prefix that names none."""
    try:
        return validate_job_id(text)
    except InvalidJobIdError:
        pass
    text = text.lower() if isinstance(text, str) else text
    if not isinstance(text, str) or not _PREFIX.match(text):
        raise InvalidJobIdError(f"invalid job id {text!r}: expected a uuid4 like 'a1b2c3d4-...', or its first "
                                "4 or more characters")
    found = sorted(p.stem for p in Path(jobs_dir).glob(f"{text}*.json") if _JOB_ID.match(p.stem))
    if not found:
        raise UnknownJobError(f"starting {text}")
    if len(found) > 1:
        shown = ", ".join(found[:5]) + (f" and {len(found) - 5} more" if len(found) > 5 else "")
        raise InvalidJobIdError(f"job id {text!r} names {len(found)} jobs ({shown}); give more of it")
    return found[0]


def _path(jobs_dir: Path, job_id: str) -> Path:
    return Path(jobs_dir) / f"{validate_job_id(job_id)}.json"


def write_job(jobs_dir: Path, record: dict[str, Any]) -> dict[str, Any]:
    path = _path(jobs_dir, record["job_id"])
    path.parent.mkdir(parents=True, exist_ok=True)
    record = {**record, "updated": time.time()}
    if record.get("status") in ("done", "failed"):
        # a finished job's progress is its whole graph; the counts of an earlier look
        # (`status` of a job still running) would contradict its status
        record.pop("progress", None)
        if record["status"] == "done":
            record.pop("error", None)  # e.g. an earlier "lost" that `resume` then finished
    # the temporary name must not end in .json: list_jobs would read a half-written one
    write_replacing(path, lambda tmp: tmp.write_text(json.dumps(record, indent=2, sort_keys=True)),
                    keep_suffix=False)
    return record


def read_job(jobs_dir: Path, job_id: str) -> dict[str, Any]:
    path = _path(jobs_dir, job_id)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise UnknownJobError(job_id) from None


def create_job(jobs_dir: Path, kind: str, spec: dict[str, Any], broker: str | None, *,
               job_id: str | None = None, nodes: list[dict] | None = None) -> dict[str, Any]:
    """A new record (status `submitted`); `nodes` lists the graph's nodes (id, stage, key)."""
    record = {
        "job_id": validate_job_id(job_id) if job_id else new_job_id(),
        "kind": kind,
        "spec": spec,
        "status": "submitted",
        "mode": "broker" if broker else "embedded",
        "created": time.time(),
        "nodes": nodes or [],
        "result": None,
        "error": None,
    }
    return write_job(jobs_dir, record)


def clear(jobs_dir: Path) -> int:
    """Delete every job record; returns how many."""
    n = 0
    for p in Path(jobs_dir).glob("*.json") if Path(jobs_dir).is_dir() else []:
        p.unlink(missing_ok=True)
        n += 1
    return n


def list_jobs(jobs_dir: Path) -> list[dict[str, Any]]:
    out = []
    for p in sorted(Path(jobs_dir).glob("*.json")):
        try:
            out.append(json.loads(p.read_text()))
        except (OSError, json.JSONDecodeError):
            continue
    return sorted(out, key=lambda r: r.get("created", 0))
