"""Content-addressed artifact store (docs/architecture.md, "Store").

An artifact is a directory `artifacts/<key[:2]>/<key>/` holding

- `arrays.npz`     the stage's arrays (numpy, never pickled),
- `manifest.json`  stage, key, JSON metadata and the sha256 of every file,
- `manifest.sha256` the sha256 of manifest.json itself.

It is written whole under a temporary name and renamed into place, so a reader sees
either nothing or a complete artifact; of two writers of one key the second rename
fails and its copy is dropped. Every read verifies the hashes, so a damaged artifact
raises `CorruptArtifactError` and is never returned as valid.

This is the backend for one machine (or one shared POSIX disk); workers on several
machines share an object store through `FsspecStore` (workers/store_fsspec.py), chosen
by `open_store` from FMGRASP_STORE.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import io
import time
import json
import os
import re
import shutil
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Protocol

import numpy as np

FORMAT = 1
_KEY = re.compile(r"^[0-9a-f]{64}$")
_ARRAY_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,63}$")


class StoreError(Exception):
    """Base of the store's errors."""


class InvalidKeyError(StoreError, ValueError):
    """A key that is not 64 lowercase hex digits (it would otherwise touch a path)."""


class MissingArtifactError(StoreError, KeyError):
    def __str__(self) -> str:
        return f"no artifact {self.args[0]}"


class CorruptArtifactError(StoreError):
    """The files on disk do not match their manifest."""


def validate_key(key: str) -> str:
    if not isinstance(key, str) or not _KEY.match(key):
        raise InvalidKeyError(f"invalid artifact key {key!r}: expected 64 lowercase hex digits")
    return key


def canonical_json(value: Any) -> str:
    """The one JSON text of a value: sorted keys, no spaces, no NaN."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False)


def artifact_key(
    stage: str,
    version: int,
    params: Mapping[str, Any],
    inputs: Mapping[str, str],
    versions: Mapping[str, Any],
) -> str:
    """sha256 over everything that decides a stage's output.

    stage    : task name, e.g. "segment"
    version  : the stage module's VERSION
    params   : the stage parameters (JSON-safe)
    inputs   : role -> key of each input artifact (or a list of keys)
    versions : dataset generator, robot model, protocol constants, key libraries
    """
    for k in inputs.values():
        for one in (k if isinstance(k, (list, tuple)) else [k]):
            validate_key(one)
    doc = {
        "stage": stage,
        "version": int(version),
        "params": params,
        "inputs": {name: list(k) if isinstance(k, (list, tuple)) else k for name, k in inputs.items()},
        "versions": dict(versions),
    }
    return hashlib.sha256(canonical_json(doc).encode()).hexdigest()


@dataclass(frozen=True)
class Artifact:
    key: str
    stage: str
    arrays: Mapping[str, np.ndarray]
    meta: Mapping[str, Any] = field(default_factory=dict)


class ArtifactStore(Protocol):
    location: str  # a path or URL that `store_at` opens again (e.g. in another process)

    def computing(self, key: str) -> contextlib.AbstractContextManager: ...
    def exists(self, key: str) -> bool: ...
    def get(self, key: str) -> Artifact: ...
    def put(self, key: str, stage: str, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> Artifact: ...
    def keys(self) -> list[str]: ...
    def delete(self, key: str) -> None: ...


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    for name, a in arrays.items():
        if not _ARRAY_NAME.match(name):
            raise ValueError(f"invalid array name {name!r}")
        if np.asarray(a).dtype == object:
            raise ValueError(f"array {name!r} has dtype object; only plain dtypes are stored")
    buf = io.BytesIO()
    # savez (not compressed): deterministic bytes for equal arrays, and fast.
    # asarray, not ascontiguousarray: the latter turns a 0-d array into shape (1,).
    np.savez(buf, **{k: np.asarray(v, order="C") for k, v in sorted(arrays.items())})
    return buf.getvalue()


_FILES = ("arrays.npz", "manifest.json", "manifest.sha256")


def _artifact(key: str, manifest: dict, npz: bytes) -> Artifact:
    """The read-only Artifact of a verified manifest and its arrays' bytes."""
    with np.load(io.BytesIO(npz), allow_pickle=False) as z:
        arrays = {name: z[name] for name in z.files}
    for a in arrays.values():
        a.setflags(write=False)
    return Artifact(key=key, stage=manifest["stage"], arrays=arrays, meta=manifest["meta"])


class LocalStore:
    """The local-filesystem backend, rooted at `<FMGRASP_HOME>/artifacts`."""

    def __init__(self, root: os.PathLike | str):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.location = str(self.root)  # what `store_at` opens again

    def _dir(self, key: str) -> Path:
        validate_key(key)
        return self.root / key[:2] / key

    @contextlib.contextmanager
    def computing(self, key: str):
        """Hold the key's compute lock (an exclusive flock on a file beside the artifact)
        while the block runs: whoever else computes the same key waits. The kernel drops
        the lock when its holder dies, however it dies, so a killed worker never leaves it
        held."""
        d = self._dir(key)
        d.parent.mkdir(parents=True, exist_ok=True)
        path = d.parent / f".lock-{key}"
        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            try:
                yield
            finally:
                if self.exists(key):
                    # whoever waits on this inode re-checks the artifact; whoever comes later sees it first
                    with contextlib.suppress(FileNotFoundError):
                        path.unlink()
                fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    def sweep(self, max_age_s: float = 3600.0) -> int:
        """Remove what killed writers and deleters left behind (`.tmp-*`, `.trash-*`
        directories older than max_age_s: a live writer's is seconds old); returns how many."""
        n, now = 0, time.time()
        for leftover in [*self.root.glob("??/.tmp-*"), *self.root.glob("??/.trash-*")]:
            try:
                if now - leftover.stat().st_mtime > max_age_s:
                    shutil.rmtree(leftover, ignore_errors=True)
                    n += 1
            except FileNotFoundError:
                continue
        return n

    def exists(self, key: str) -> bool:
        d = self._dir(key)
        return all((d / name).is_file() for name in _FILES)

    def keys(self) -> list[str]:
        return sorted(
            p.name
            for p in self.root.glob("??/*")
            if _KEY.match(p.name) and (p / "manifest.sha256").is_file()
        )

    def put(
        self,
        key: str,
        stage: str,
        arrays: Mapping[str, np.ndarray],
        meta: Mapping[str, Any],
    ) -> Artifact:
        final = self._dir(key)
        if final.exists():
            try:
                return self.get(key)
            except CorruptArtifactError:
                self.delete(key)  # a damaged leftover would block the rename for good
        npz = _npz_bytes(arrays)
        manifest = canonical_json(
            {
                "format": FORMAT,
                "key": key,
                "stage": stage,
                "meta": dict(meta),
                "files": {"arrays.npz": _sha256(npz)},
            }
        ).encode()
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = final.parent / f".tmp-{key[:8]}-{uuid.uuid4().hex}"
        tmp.mkdir()
        try:
            for name, data in (
                ("arrays.npz", npz),
                ("manifest.json", manifest),
                ("manifest.sha256", _sha256(manifest).encode()),
            ):
                with open(tmp / name, "wb") as f:
                    f.write(data)
                    f.flush()
                    os.fsync(f.fileno())
            for _ in range(3):
                try:
                    os.rename(tmp, final)
                    break
                except OSError:
                    # Another writer renamed its complete copy first: theirs stands,
                    # unless what is there is damaged, which is cleared for ours.
                    try:
                        theirs = self.get(key)
                    except CorruptArtifactError:
                        self.delete(key)
                    except MissingArtifactError:
                        pass  # deleted in between: try again
                    else:
                        shutil.rmtree(tmp, ignore_errors=True)
                        return theirs
            else:
                raise StoreError(f"artifact {key}: could not rename {tmp} into place")
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        # what was just written, from memory (the same decoding as `get`, no second read)
        return _artifact(key, json.loads(manifest), npz)

    def get(self, key: str) -> Artifact:
        d = self._dir(key)
        try:
            manifest = (d / "manifest.json").read_bytes()
            manifest_hash = (d / "manifest.sha256").read_text().strip()
        except FileNotFoundError:
            if d.is_dir():  # the directory is there, so something removed a file from it
                raise CorruptArtifactError(f"artifact {key}: a manifest file is missing") from None
            raise MissingArtifactError(key) from None
        if _sha256(manifest) != manifest_hash:
            raise CorruptArtifactError(f"artifact {key}: manifest does not match its hash")
        doc = json.loads(manifest)
        if doc.get("key") != key or doc.get("format") != FORMAT:
            raise CorruptArtifactError(f"artifact {key}: manifest names another key or format")
        try:
            npz = (d / "arrays.npz").read_bytes()
        except FileNotFoundError:
            raise CorruptArtifactError(f"artifact {key}: arrays.npz is missing") from None
        if _sha256(npz) != doc["files"]["arrays.npz"]:
            raise CorruptArtifactError(f"artifact {key}: arrays.npz does not match its hash")
        return _artifact(key, doc, npz)

    def delete(self, key: str) -> None:
        d = self._dir(key)
        if not d.exists():
            return
        # Move it aside first so no reader ever sees a half-deleted directory.
        trash = d.parent / f".trash-{key[:8]}-{uuid.uuid4().hex}"
        try:
            os.rename(d, trash)
        except FileNotFoundError:
            return
        shutil.rmtree(trash, ignore_errors=True)

    def size_bytes(self) -> int:
        return sum(p.stat().st_size for p in self.root.rglob("*") if p.is_file())

    def clear(self) -> int:
        """Delete every artifact (and leftover temporaries); returns how many artifacts."""
        n = len(self.keys())
        for sub in self.root.iterdir():
            if sub.is_dir():
                shutil.rmtree(sub, ignore_errors=True)
        return n


def store_at(location: str) -> ArtifactStore:
    """The store at a location: an fsspec URL (`s3://bucket/prefix`, `file:///dir`, ...)
    opens the object-store backend (workers/store_fsspec.py, imported only then); a plain
    path, the local one."""
    if "://" in location:
        from workers.store_fsspec import FsspecStore

        return FsspecStore(location)
    return LocalStore(location)


def open_store(settings) -> ArtifactStore:
    """The store the settings name: FMGRASP_STORE when set (workers on several machines
    share it), else the local store under FMGRASP_HOME. Every store is opened here; a bad
    URL raises SetupError (a message and exit 2 in the CLI)."""
    from workers.settings import check_store_url

    if settings.store_url:
        check_store_url(settings.store_url)
    return store_at(settings.store_url or str(settings.artifacts_dir))
