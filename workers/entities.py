"""Every Rerun entity path fmgrasp writes, and where it is drawn (docs/architecture.md, "Recordings").

Paths start with what they show, so the blueprint can give each its view:

- `source/...`: the model (deformation 0, scanned once per job): `scan/view_07`
  (camera pose) with `scan/view_07/camera` (pinhole) and its `depth` below, the arm at
  `scan/arm/view_07`, `scan/cloud`, `mesh`, `segments`, `region` with `region/grasps`;
- `target/d<K>/t<T>/...`: deformation K in trial T (`scan/...`, `mesh`);
- `match/<method>/d<K>/t<T>/{source,target_colored_by_source,error}`;
- `transfer/<method>/d<K>/t<T>/{target,kabsch,replanned,chosen}`;
- `eval/<method>/d<K>/t<T>/{object,gripper,phase,success/*,slip_mm/*}` on `sim_time`.

A job over several objects (Table I) puts the object's name after the role or method
(`source/pliers/...`, `match/fm/pliers/d1/t1`). So that no two entities are drawn on one
spot, each shape's pieces lie in a grid: one row per shape or trial (the job assigns
`slot` numbers), one column per kind (`COLUMNS`), `SPACING` apart; the offset is the
Transform3D of the piece's root entity.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from workers.contract import Context

#: m between two cells of the layout grid (the largest object is ~0.45 m long)
SPACING = 0.7
COLUMNS = {"scan": 0, "mesh": 1, "segments": 2, "region": 3, "match_source": 4, "match_target": 5,
           "match_error": 6, "transfer": 7, "eval": 8}


def offset(ctx: "Context", column: str) -> list[float]:
    """(3,) translation of a piece of `ctx`'s shape: row ctx.slot along x, its column along y."""
    return [SPACING * ctx.slot, SPACING * COLUMNS[column], 0.0]


def role(ctx: "Context") -> str:
    """`source`, `target/d3/t1` (with the object after the role in a multi-object job)."""
    obj = f"/{ctx.object}" if ctx.object else ""
    if ctx.role == "source":
        return f"source{obj}"
    if ctx.role == "target":
        return f"target{obj}/d{ctx.deformation}/t{ctx.trial}"
    return f"job{obj}"


def _method_root(kind: str, ctx: "Context") -> str:
    obj = f"/{ctx.object}" if ctx.object else ""
    return f"{kind}/{ctx.method}{obj}/d{ctx.deformation}/t{ctx.trial}"


def mesh(ctx: "Context") -> str:
    return f"{role(ctx)}/mesh"


def segments(ctx: "Context") -> str:
    return f"{role(ctx)}/segments"


def region(ctx: "Context") -> str:
    return f"{role(ctx)}/region"


def grasps(ctx: "Context") -> str:
    return f"{region(ctx)}/grasps"


def scan_root(ctx: "Context") -> str:
    return f"{role(ctx)}/scan"


def scan_view(ctx: "Context", view: int) -> str:
    return f"{scan_root(ctx)}/view_{int(view):02d}"


def scan_camera(ctx: "Context", view: int) -> str:
    """The pinhole under a view's camera pose: only things in that camera's frame go below."""
    return f"{scan_view(ctx, view)}/camera"


def scan_depth(ctx: "Context", view: int) -> str:
    return f"{scan_camera(ctx, view)}/depth"


def scan_cloud(ctx: "Context") -> str:
    return f"{scan_root(ctx)}/cloud"


def robot(ctx: "Context", view: int) -> str:
    """The arm's stick figure at a view, in the base frame (so not under the camera)."""
    return f"{scan_root(ctx)}/arm/view_{int(view):02d}"


def match_source(ctx: "Context") -> str:
    return f"{_method_root('match', ctx)}/source"


def match_target_colored(ctx: "Context") -> str:
    return f"{_method_root('match', ctx)}/target_colored_by_source"


def match_error(ctx: "Context") -> str:
    return f"{_method_root('match', ctx)}/error"


def transfer_root(ctx: "Context") -> str:
    return _method_root("transfer", ctx)


def eval_root(ctx: "Context") -> str:
    return _method_root("eval", ctx)


#: The top-level entity of each view of the blueprint.
VIEWS = ("source", "target", "match", "transfer", "eval")
