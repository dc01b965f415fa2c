"""One BLAS/OpenMP thread per process (docs/architecture.md, "Service").

Several worker processes share the cores, and nested BLAS threads only make them fight.
`one_thread()` works whatever was imported before it: the environment variables reach
libraries loaded later (and child processes), `threadpool_limits` the ones already
loaded. An explicit user setting of the variables wins. Called by the CLI's entry point
and by every worker process as it starts.
"""

from __future__ import annotations

import os

_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")


def one_thread() -> None:
    for var in _VARS:
        os.environ.setdefault(var, "1")
    from threadpoolctl import threadpool_limits

    threadpool_limits(int(os.environ["OPENBLAS_NUM_THREADS"]))
