"""Every stage's declaration (workers.contract.Stage), one module each, registered here.

Adding a stage: write its pure function in `pipeline/`, declare it in a module here,
add it to `_MODULES`, test it (docs/architecture.md, "Stages").
"""

from __future__ import annotations

from workers.contract import Stage
from workers.stages import (basis, convex_parts, evaluate, match, match_eval, mesh, object_mesh, plan, region, results,
                            scan, segment, transfer)

_MODULES = (scan, mesh, object_mesh, convex_parts, segment, region, basis, match, match_eval, plan, transfer, evaluate,
            results)

STAGES: dict[str, Stage] = {m.STAGE.name: m.STAGE for m in _MODULES}

__all__ = ["STAGES"]
