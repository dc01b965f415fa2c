"""One BLAS/OpenMP thread per process, and how many threads a match may use
(docs/architecture.md, "Service").

Several worker processes share the cores, and nested BLAS threads only make them fight.
`one_thread()` works whatever was imported before it: the environment variables reach
libraries loaded later (and child processes), `threadpool_limits` the ones already
loaded. An explicit user setting of the variables wins. Called by the CLI's entry point
and by every worker process as it starts.

`match_threads()`: a functional-map match runs its restarts (and its two bases, and its
shell candidates) in parallel threads, each on one BLAS thread, with the same maps
whatever the count (`pipeline.match.fm._each`). A worker's pool process gets 1 - its
siblings hold the other cores - and a process that runs stages itself (the embedded
mode, `fmgrasp correspond`) every core it may use. FMGRASP_MATCH_THREADS overrides both.
"""

from __future__ import annotations

import os

_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")
MATCH_THREADS_ENV = "FMGRASP_MATCH_THREADS"

_in_worker_process = False
_open3d_limited = False


def one_thread() -> None:
    for var in _VARS:
        os.environ.setdefault(var, "1")
    from threadpoolctl import threadpool_limits

    threadpool_limits(int(os.environ["OPENBLAS_NUM_THREADS"]))


def one_open3d_thread() -> None:
    """Open3D's own CPU threads (oneTBB: RaycastingScene's distance, occupancy and
    closest-point queries) down to one; TBB reads no environment variable, so it takes
    Open3D's call. Measured: 400k distance + occupancy queries took 12.5-12.7 s wall and
    16.2-16.6 s of CPU in a one-BLAS-thread process, so a worker's mesh stage (the
    relaxation onto the dense surface, the reconstruction error) and the simulated body's
    inside tests drew on every core. Run by a worker's task before its first stage (the
    import costs seconds, too long for the pool process's start-up), once per process."""
    global _open3d_limited
    if _open3d_limited:
        return
    import open3d as o3d

    o3d.utility.set_max_threads(1)
    _open3d_limited = True


def mark_worker_process() -> None:
    """Called as a worker's pool process starts: its matches run in one thread."""
    global _in_worker_process
    _in_worker_process = True


def match_threads() -> int:
    """Threads for one match in this process (module docstring); a bad
    FMGRASP_MATCH_THREADS is a SetupError."""
    given = os.environ.get(MATCH_THREADS_ENV, "").strip()
    if given:
        if not given.isdigit() or int(given) < 1:
            from workers.settings import SetupError

            raise SetupError(f"{MATCH_THREADS_ENV} must be an integer >= 1, got {given!r}")
        return int(given)
    return 1 if _in_worker_process else max(1, len(os.sched_getaffinity(0)))
