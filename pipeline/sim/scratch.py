"""Scratch files that PyBullet must read from disk (the merged robot URDF, an object's
convex hulls), in one folder per process.

Each file lives for the milliseconds of one load and is unlinked in a `finally`; a process
killed with SIGKILL in that window skips the `finally`. So every process keeps its files in
`<tmp>/fmgrasp-<uid>/<pid>/`, and the first process to ask for its folder after such a
death removes the dead one's (a folder whose pid no longer runs, holding nothing newer
than STALE_S seconds: the age guard keeps a live process of another PID namespace that
shares /tmp from losing a file it is loading). Every request for a folder sweeps: a
listing of a few entries, next to a PyBullet load that takes tens of milliseconds.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import time
from pathlib import Path

#: Bump when an output changes for the same input; it enters cache keys (a scratch
#: file's place changes no output: the URDF names its meshes by absolute path).
VERSION = 1

#: A dead process's scratch folder is removed only when nothing in it is newer than this.
STALE_S = 600.0


def _root() -> Path:
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"fmgrasp-{uid}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # runs, as another user
        return True
    return True


def _newest_mtime(folder: Path) -> float:
    times = [folder.stat().st_mtime]
    for entry in folder.iterdir():
        with contextlib.suppress(OSError):  # removed meanwhile
            times.append(entry.stat().st_mtime)
    return max(times)


def sweep(root: Path | None = None, *, now: float | None = None) -> list[Path]:
    """Remove the scratch folders of processes that no longer run (module docstring);
    returns the folders removed. Never raises: a folder it cannot remove stays."""
    root = _root() if root is None else Path(root)
    now = time.time() if now is None else now
    removed = []
    try:
        entries = list(root.iterdir())
    except OSError:
        return removed
    for folder in entries:
        if not folder.name.isdigit() or int(folder.name) == os.getpid() or _alive(int(folder.name)):
            continue
        try:
            if now - _newest_mtime(folder) < STALE_S:
                continue
            shutil.rmtree(folder)
        except OSError:
            continue
        removed.append(folder)
    return removed


def folder() -> Path:
    """This process's scratch folder (a fork gets its own), created if missing, after a
    sweep of dead processes' folders."""
    sweep()
    path = _root() / str(os.getpid())
    path.mkdir(parents=True, exist_ok=True)
    return path


@contextlib.contextmanager
def scratch_file(suffix: str, prefix: str):
    """Yield the path of a new empty file in this process's scratch folder; it is unlinked
    on exit (and swept by a later process if this one is killed first)."""
    fd, path = tempfile.mkstemp(suffix=suffix, prefix=prefix, dir=folder())
    os.close(fd)
    try:
        yield path
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
