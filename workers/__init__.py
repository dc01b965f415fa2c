"""The service: Celery app and tasks, artifact store, Rerun recordings, job records.

`workers` adapts each pure `pipeline` stage to a task; it never imports `cli`.
"""

import os

# One BLAS/OpenMP thread per worker process (DESIGN §4): several worker processes share
# the cores, and nested BLAS threads only make them fight. Set before numpy loads; an
# explicit user setting wins.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS"):
    os.environ.setdefault(_var, "1")
