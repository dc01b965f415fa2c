"""The service: stage declarations and their Celery tasks, the artifact store, job
graphs, Rerun recordings, job records.

`workers` adapts each pure `pipeline` stage to a task; it never imports `cli`.
"""
