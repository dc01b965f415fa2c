"""fmgrasp's pure computation: every stage is a function from plain data to plain data.

Nothing here imports Celery, Rerun, the artifact store or the CLI (DESIGN §2); a test
over the import graph keeps it so.
"""
