"""One Celery task per stage (DESIGN §4), in modules by what they do.

Every task has the same shape: take JSON (a context naming the job and the shape's role,
the stage parameters, upstream results carrying artifact keys), decide its output key
from those inputs, compute only on a cache miss, log to the job's Rerun recording from
the artifact (hit or miss, so every recording is complete), and return a small JSON
result (`workers.stage.result`).

Ground truth (each mesh vertex's template vertex `gt_template_index` and part `gt_part`)
travels in mesh artifacts for evaluation only: `segment` reads it to stand in for the
user's region choice (DESIGN §1.1), `match_eval` to score a map; nothing else does.
"""

from workers.tasks.match import basis, match, match_eval
from workers.tasks.meshes import convex_parts, mesh, object_mesh, scan
from workers.tasks.segment import segment

__all__ = ["basis", "convex_parts", "match", "match_eval", "mesh", "object_mesh", "scan", "segment"]
