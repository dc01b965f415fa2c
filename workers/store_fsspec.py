"""The artifact store on an fsspec URL (s3://, gs://, az://, file://, memory://, ...), for
workers on several machines (docs/architecture.md, "Store").

Object stores have no atomic directory rename, so an artifact is published the other way
round: its objects under `<url>/<key[:2]>/<key>/` are

- `arrays-<sha256>.npz` the stage's arrays, named by the sha256 of their bytes,
- `manifest`            written last: one line with the sha256 of the rest, then the
                        canonical JSON of format, key, stage, meta and the arrays object's
                        name and sha256.

The manifest is the single visibility point: `exists`, `keys` and `get` look only for it,
and it is written only once the arrays object is complete, so a reader on another machine
sees either nothing or a whole artifact; arrays without a manifest (a killed writer's) are
invisible and `sweep` removes them after max_age_s. Every object is written whole: an
object store shows a PUT only once its upload completes; on any other filesystem (a local
or NFS directory, sftp, ...) where a file is visible while it grows, it is written under
`<key[:2]>/.tmp-*` and renamed into place. Every read verifies both hashes, so a damaged
artifact raises `CorruptArtifactError`, never comes back as valid.

Two writers of one key write the same bytes to the same names (stage outputs are
deterministic and the arrays object is named by its content), so each write is idempotent
and whichever lands last leaves a valid artifact. Should two writers' arrays differ, the
last manifest wins and the other arrays object is an orphan `sweep` removes later.

`computing(key)` cannot flock a remote file; it takes a best-effort lease instead (see
`FsspecStore.computing`). A lost race only means the stage is computed twice, which is
safe for the reason above.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import socket
import threading
import time
import uuid
from datetime import datetime, timezone
from typing import Any, Mapping

import numpy as np

from workers.artifacts import (
    _KEY,
    Artifact,
    CorruptArtifactError,
    MissingArtifactError,
    _artifact,
    _npz_bytes,
    _sha256,
    canonical_json,
    validate_key,
)
from workers.settings import SetupError

FORMAT = 1
MANIFEST = "manifest"
_ARRAYS = re.compile(r"^arrays-([0-9a-f]{64})\.npz$")
_LEASE = ".lease-"
_TMP = ".tmp-"

#: Protocols whose writes become visible whole, only once complete (an object PUT); any
#: other filesystem gets a temporary name and a rename.
WHOLE_OBJECT_PROTOCOLS = frozenset({"s3", "s3a", "gs", "gcs", "az", "abfs", "abfss", "adl", "oss", "memory"})


class FsspecStore:
    """The store at an fsspec URL; the same protocol and guarantees as `LocalStore`.

    lease_ttl_s : a compute lease not refreshed for this long is taken to be a dead
                  holder's (its holder refreshes it every ttl/4 while it computes)
    settle_s    : how long a lease writer waits before reading back who won
    poll_s      : how often a waiter looks for the artifact or a free lease
    """

    def __init__(self, url: str, *, lease_ttl_s: float = 60.0, settle_s: float = 0.1, poll_s: float = 0.25):
        from fsspec.core import url_to_fs

        try:
            self.fs, root = url_to_fs(url)
        except (ValueError, ImportError, TypeError) as e:
            raise SetupError(f"cannot open the artifact store {url!r}: {e}") from None
        self.location = url
        self.root = root.rstrip("/")
        protocols = {self.fs.protocol} if isinstance(self.fs.protocol, str) else set(self.fs.protocol)
        self._whole_objects = bool(protocols & WHOLE_OBJECT_PROTOCOLS)
        self.lease_ttl_s, self.settle_s, self.poll_s = lease_ttl_s, settle_s, poll_s
        if not self._whole_objects:
            try:
                self.fs.makedirs(self.root, exist_ok=True)
            except OSError as e:  # a path under a file, one the user may not create, ...
                raise SetupError(f"cannot open the artifact store {url!r}: cannot create {self.root!r} "
                                 f"({e.strerror or type(e).__name__})") from None

    def __repr__(self) -> str:
        return f"FsspecStore({self.location!r})"

    # -- paths and whole-object I/O -------------------------------------------------

    def _dir(self, key: str) -> str:
        validate_key(key)
        return f"{self.root}/{key[:2]}/{key}"

    def _fresh(self, path: str) -> None:
        # Listing caches (s3fs, gcsfs) would hide what another machine wrote since.
        self.fs.invalidate_cache(path)

    def _write(self, path: str, data: bytes) -> None:
        """Write one object so that no reader ever sees part of it."""
        if self._whole_objects:
            self.fs.pipe_file(path, data)
            return
        parent, name = path.rsplit("/", 1)
        shard = parent if name.startswith(_LEASE) else parent.rsplit("/", 1)[0]
        tmp = f"{shard}/{_TMP}{uuid.uuid4().hex}"
        self.fs.makedirs(parent, exist_ok=True)
        try:
            self.fs.pipe_file(tmp, data)
            self.fs.mv(tmp, path)
        except BaseException:
            with contextlib.suppress(OSError):
                self.fs.rm_file(tmp)
            raise

    def _read(self, path: str) -> bytes:
        return self.fs.cat_file(path)

    # -- the protocol ---------------------------------------------------------------

    def exists(self, key: str) -> bool:
        d = self._dir(key)
        self._fresh(d)
        return self.fs.exists(f"{d}/{MANIFEST}")

    def keys(self) -> list[str]:
        self._fresh(self.root)
        found = []
        for path in self.fs.glob(f"{self.root}/*/*/{MANIFEST}"):
            shard, key = path.rstrip("/").split("/")[-3:-1]
            if _KEY.match(key) and shard == key[:2]:
                found.append(key)
        return sorted(found)

    def get(self, key: str) -> Artifact:
        d = self._dir(key)
        self._fresh(d)
        try:
            raw = self._read(f"{d}/{MANIFEST}")
        except FileNotFoundError:
            raise MissingArtifactError(key) from None
        doc, name, digest = _parse_manifest(key, raw)
        try:
            npz = self._read(f"{d}/{name}")
        except FileNotFoundError:
            if not self.fs.exists(f"{d}/{MANIFEST}"):
                raise MissingArtifactError(key) from None  # deleted while we read it
            raise CorruptArtifactError(f"artifact {key}: {name} is missing") from None
        if _sha256(npz) != digest:
            raise CorruptArtifactError(f"artifact {key}: {name} does not match its hash")
        return _artifact(key, doc, npz)

    def put(self, key: str, stage: str, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> Artifact:
        d = self._dir(key)
        if self.exists(key):
            # A damaged one is simply written over below: same names, whole objects.
            with contextlib.suppress(CorruptArtifactError, MissingArtifactError):
                return self.get(key)
        npz = _npz_bytes(arrays)
        digest = _sha256(npz)
        name = f"arrays-{digest}.npz"
        body = canonical_json({"format": FORMAT, "key": key, "stage": stage, "meta": dict(meta),
                               "files": {name: digest}}).encode()
        self._write(f"{d}/{name}", npz)
        self._write(f"{d}/{MANIFEST}", _sha256(body).encode() + b"\n" + body)  # the visibility point
        return _artifact(key, json.loads(body), npz)

    def delete(self, key: str) -> None:
        d = self._dir(key)
        self._fresh(d)
        # The manifest first: from then on the artifact is invisible, whatever is left.
        with contextlib.suppress(FileNotFoundError):
            self.fs.rm_file(f"{d}/{MANIFEST}")
        with contextlib.suppress(FileNotFoundError):
            self.fs.rm(d, recursive=True)

    @contextlib.contextmanager
    def computing(self, key: str):
        """Hold the key's compute lease while the block runs: whoever else computes the
        same key meanwhile, on any machine, waits and then reads the artifact.

        A remote filesystem has no flock and (portably) no compare-and-swap, so the lease
        is best effort: an object `<key[:2]>/.lease-<key>` with an owner id and a time.
        A taker writes it when it is absent or expired, waits settle_s, and holds it if it
        reads back its own id (of near-simultaneous takers the last write wins). The
        holder refreshes it every ttl/4 from a thread, so a long stage keeps it; a killed
        holder's lease expires after lease_ttl_s (times are the writers' clocks: skew
        must stay well under the TTL). Should two still both compute, nothing breaks:
        the content is deterministic and every write idempotent (module docstring), so
        the lease only saves work and never guards correctness."""
        d = self._dir(key)
        path = f"{d.rsplit('/', 1)[0]}/{_LEASE}{key}"
        me = uuid.uuid4().hex
        if not self._acquire(key, path, me):
            yield  # the artifact is there: the caller's re-check finds it
            return
        stop = threading.Event()
        beat = threading.Thread(target=self._heartbeat, args=(path, me, stop), daemon=True,
                                name=f"lease-{key[:8]}")
        beat.start()
        try:
            yield
        finally:
            stop.set()
            beat.join()
            if (self._lease(path) or {}).get("owner") == me:
                with contextlib.suppress(FileNotFoundError):
                    self.fs.rm_file(path)

    def _lease(self, path: str) -> dict | None:
        """The lease's document, or None when there is none (an unreadable one counts as none)."""
        self._fresh(path)
        try:
            doc = json.loads(self._read(path))
            return doc if isinstance(doc, dict) and isinstance(doc.get("t"), (int, float)) else None
        except (FileNotFoundError, ValueError, UnicodeDecodeError):
            return None

    def _write_lease(self, path: str, me: str) -> None:
        self._write(path, canonical_json({"owner": me, "host": socket.gethostname(), "pid": os.getpid(),
                                          "t": time.time()}).encode())

    def _acquire(self, key: str, path: str, me: str) -> bool:
        """True once this caller holds the lease, False once the artifact exists."""
        while True:
            if self.exists(key):
                return False
            lease = self._lease(path)
            if lease is None or time.time() - lease["t"] > self.lease_ttl_s:
                self._write_lease(path, me)
                time.sleep(self.settle_s)  # let a near-simultaneous taker's write land
                if (self._lease(path) or {}).get("owner") == me:
                    return True
            time.sleep(self.poll_s)

    def _heartbeat(self, path: str, me: str, stop: threading.Event) -> None:
        while not stop.wait(self.lease_ttl_s / 4):
            try:
                if (self._lease(path) or {}).get("owner") == me:  # never overwrite a taker's
                    self._write_lease(path, me)
            except OSError:
                continue  # a missed refresh is retried; the TTL allows three

    # -- housekeeping ---------------------------------------------------------------

    def sweep(self, max_age_s: float = 3600.0) -> int:
        """Remove, when older than max_age_s (a live writer's are seconds old), what killed
        writers left: objects of a key without a manifest, arrays objects its manifest does
        not name, temporaries and expired leases. Returns how many objects. One listing of
        the whole store: run at worker start and job submission, not per task."""
        self._fresh(self.root)
        try:
            listing = self.fs.find(self.root, detail=True)
        except FileNotFoundError:
            return 0
        now, n = time.time(), 0
        per_key: dict[str, dict[str, dict]] = {}
        for path, info in listing.items():
            parts = path[len(self.root):].strip("/").split("/")
            if len(parts) == 3 and _KEY.match(parts[1]):
                per_key.setdefault(parts[1], {})[parts[2]] = {**info, "name": path}
            elif len(parts) == 2 and parts[1].startswith((_TMP, _LEASE)):
                if parts[1].startswith(_LEASE):
                    lease = self._lease(path)
                    if lease is not None and now - lease["t"] <= max(max_age_s, self.lease_ttl_s):
                        continue
                if self._old(info, now, max_age_s) and self._remove(path):
                    n += 1
        for key, objects in per_key.items():
            named = set()
            if MANIFEST in objects:
                try:
                    named = {_parse_manifest(key, self._read(objects[MANIFEST]["name"]))[1], MANIFEST}
                except (CorruptArtifactError, FileNotFoundError):
                    continue  # the next reader finds it damaged and has it recomputed
            for name, info in objects.items():
                if name not in named and self._old(info, now, max_age_s) and self._remove(info["name"]):
                    n += 1
        return n

    def _old(self, info: dict, now: float, max_age_s: float) -> bool:
        t = _mtime(info)
        if t is None:
            with contextlib.suppress(Exception):
                t = self.fs.modified(info["name"]).timestamp()
        return t is not None and now - t > max_age_s  # never remove what cannot be aged

    def _remove(self, path: str) -> bool:
        try:
            self.fs.rm_file(path)
            return True
        except FileNotFoundError:
            return False

    def size_bytes(self) -> int:
        self._fresh(self.root)
        try:
            return sum(int(info.get("size") or 0) for info in self.fs.find(self.root, detail=True).values())
        except FileNotFoundError:
            return 0

    def clear(self) -> int:
        """Delete every artifact (and leftovers); returns how many artifacts."""
        n = len(self.keys())
        try:
            shards = self.fs.ls(self.root, detail=False)
        except FileNotFoundError:
            return n
        for shard in shards:
            with contextlib.suppress(FileNotFoundError):
                self.fs.rm(shard, recursive=True)
        return n


def _parse_manifest(key: str, raw: bytes) -> tuple[dict, str, str]:
    """(document, arrays object name, its sha256) of a manifest that matches its own hash
    and names this key, this format and one well-formed arrays object."""
    head, sep, body = raw.partition(b"\n")
    if not sep or _sha256(body).encode() != head:
        raise CorruptArtifactError(f"artifact {key}: manifest does not match its hash")
    try:
        doc = json.loads(body)
        [(name, digest)] = doc["files"].items()
    except (ValueError, UnicodeDecodeError, KeyError, TypeError, AttributeError):
        raise CorruptArtifactError(f"artifact {key}: manifest is not a manifest") from None
    m = _ARRAYS.match(name)
    if doc.get("key") != key or doc.get("format") != FORMAT or not m or m.group(1) != digest:
        raise CorruptArtifactError(f"artifact {key}: manifest names another key, format or arrays object")
    return doc, name, digest


def _mtime(info: dict) -> float | None:
    """An object's modification time from an fsspec listing entry (each filesystem names
    it its own way), as a Unix time; None if it has none."""
    for field in ("mtime", "LastModified", "last_modified", "updated", "created"):
        t = info.get(field)
        if isinstance(t, (int, float)):
            return float(t)
        if isinstance(t, str):
            with contextlib.suppress(ValueError):
                t = datetime.fromisoformat(t.replace("Z", "+00:00"))
        if isinstance(t, datetime):
            return (t if t.tzinfo else t.replace(tzinfo=timezone.utc)).timestamp()
    return None
