"""fmgrasp's pure computation: every stage is a function from plain data to plain data.

Nothing here imports Celery, Rerun, the artifact store or the CLI (docs/architecture.md,
"Stages"); a test over the import graph keeps it so. Importing it has no side effects
(PyBullet loads only when a simulation starts: `pipeline.sim.quiet_pybullet`).
"""
