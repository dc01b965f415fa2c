"""Rerun recordings, one `.rrd` file per stage and shape (docs/architecture.md, "Recordings").

Every stage of a job writes `recordings/<job_id>/<stage>-<part>.rrd` through its own
`RecordingStream` with `recording_id=<job_id>`, so the files of a job open together as
one recording (`fmgrasp view JOB`). Workers on other processes or hosts can write their
files independently; nothing is shared but the id.
"""

from __future__ import annotations

import contextlib
import re
import uuid
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

import numpy as np

from workers.jobs import validate_job_id

if TYPE_CHECKING:  # rerun loads in the tasks that log, not in every CLI command
    import rerun as rr

APPLICATION_ID = "fmgrasp"
_PART = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,80}$")


def recording_path(recordings_dir: Path, job_id: str, stage: str, part: str) -> Path:
    validate_job_id(job_id)
    name = f"{stage}-{part}"
    if not _PART.match(name):
        raise ValueError(f"invalid recording name {name!r}")
    return recordings_dir / job_id / f"{name}.rrd"


@contextlib.contextmanager
def stage_recording(recordings_dir: Path, job_id: str, stage: str, part: str) -> Iterator[rr.RecordingStream]:
    """A recording stream saving to the stage's file; flushed and closed on exit.

    The file is written under a temporary name and renamed when complete, so a viewer
    (or a crash) never leaves a truncated `.rrd` in place of a good one.
    """
    import rerun as rr

    path = recording_path(recordings_dir, job_id, stage, part)
    path.parent.mkdir(parents=True, exist_ok=True)
    # unique, so a redelivered task running beside the original never shares a file
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:12]}.tmp")
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=job_id)
    rec.save(str(tmp))
    try:
        yield rec
    except BaseException:
        rec.disconnect()
        tmp.unlink(missing_ok=True)
        raise
    rec.flush()
    rec.disconnect()
    tmp.replace(path)


def size_bytes(recordings_dir: Path) -> int:
    d = Path(recordings_dir)
    return sum(p.stat().st_size for p in d.rglob("*") if p.is_file()) if d.is_dir() else 0


def clear(recordings_dir: Path) -> int:
    """Delete every job's recordings; returns how many jobs had some."""
    import shutil

    d = Path(recordings_dir)
    if not d.is_dir():
        return 0
    n = 0
    for sub in d.iterdir():
        if sub.is_dir():
            shutil.rmtree(sub, ignore_errors=True)
            n += 1
    return n


def job_recordings(recordings_dir: Path, job_id: str) -> list[Path]:
    validate_job_id(job_id)
    d = recordings_dir / job_id
    return sorted(d.glob("*.rrd")) if d.is_dir() else []


def log_mesh(rec: rr.RecordingStream, path: str, vertices: np.ndarray, faces: np.ndarray,
             colors: np.ndarray | None = None) -> None:
    """vertices (n, 3) float, faces (m, 3) int, colors (n, 3|4) uint8 or None."""
    import rerun as rr

    rec.log(
        path,
        rr.Mesh3D(
            vertex_positions=np.asarray(vertices, np.float32),
            triangle_indices=np.asarray(faces, np.uint32),
            vertex_colors=None if colors is None else np.asarray(colors, np.uint8),
        ),
        static=True,
    )


def palette(n: int) -> np.ndarray:
    """(n, 3) uint8: n well-separated colours (tab10, then tab20), for segment ids."""
    import matplotlib

    cmap = matplotlib.colormaps["tab10" if n <= 10 else "tab20"]
    return (np.array([cmap(i % cmap.N)[:3] for i in range(n)]) * 255).astype(np.uint8)


def heat(values: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """(n,) float → (n, 3) uint8 viridis colours, 0 → dark, vmax (default: max) → yellow."""
    import matplotlib

    v = np.asarray(values, float)
    top = float(vmax if vmax is not None else (v.max() if v.size else 1.0)) or 1.0
    rgb = matplotlib.colormaps["viridis"](np.clip(v / top, 0, 1))[:, :3]
    return (rgb * 255).astype(np.uint8)


def position_colors(vertices: np.ndarray) -> np.ndarray:
    """(n, 3) uint8: each vertex coloured by its position in the bounding box (x→R, y→G,
    z→B), a smooth colouring that makes a correspondence's errors visible when it is
    pulled through a map onto another shape."""
    v = np.asarray(vertices, float)
    lo, hi = v.min(0), v.max(0)
    return (40 + 200 * (v - lo) / np.maximum(hi - lo, 1e-12)).astype(np.uint8)


# --------------------------------------------------------------------------- what stages log


def log_part_mesh(rec: rr.RecordingStream, role_path: str, mesh_artifact) -> None:
    """A mesh artifact coloured by the dataset part of each vertex (for the viewer only)."""
    from pipeline import objects
    from workers import entities

    a = mesh_artifact.arrays
    colors = objects.part_colors(tuple(mesh_artifact.meta["part_names"]))[a["gt_part"]]
    log_mesh(rec, entities.mesh(role_path), a["vertices"], a["faces"], colors)


def log_segments(rec: rr.RecordingStream, role_path: str, mesh_artifact, seg) -> None:
    from workers import entities

    a = mesh_artifact.arrays
    log_mesh(rec, entities.segments(role_path), a["vertices"], a["faces"], palette(seg.n_segments)[seg.labels])


def log_region(rec: rr.RecordingStream, role_path: str, mesh_artifact, mask: np.ndarray) -> None:
    from workers import entities

    a = mesh_artifact.arrays
    highlight = np.where(np.asarray(mask)[:, None], [230, 40, 40], [190, 190, 190]).astype(np.uint8)
    log_mesh(rec, entities.region(role_path), a["vertices"], a["faces"], highlight)


def side_by_side(v1: np.ndarray, v2: np.ndarray) -> np.ndarray:
    """(3,) offset that puts shape 2 beside shape 1 in the viewer."""
    return np.array([0.0, (v1[:, 1].max() - v2[:, 1].min()) + 0.05, 0.0])


def log_match(rec: rr.RecordingStream, ctx, mesh_1, mesh_2, p2p_21: np.ndarray) -> None:
    """The source coloured by position, and the target coloured through the map."""
    from workers import entities

    v1, v2 = mesh_1.arrays["vertices"], mesh_2.arrays["vertices"]
    colors_1 = position_colors(v1)
    log_mesh(rec, entities.match_source(ctx.method, ctx.deformation, ctx.trial), v1, mesh_1.arrays["faces"], colors_1)
    log_mesh(rec, entities.match_target_colored(ctx.method, ctx.deformation, ctx.trial), v2 + side_by_side(v1, v2),
             mesh_2.arrays["faces"], colors_1[np.asarray(p2p_21)])


def log_match_error(rec: rr.RecordingStream, ctx, mesh_1, mesh_2, errors_2: np.ndarray) -> None:
    from workers import entities

    v1, v2 = mesh_1.arrays["vertices"], mesh_2.arrays["vertices"]
    log_mesh(rec, entities.match_error(ctx.method, ctx.deformation, ctx.trial), v2 + side_by_side(v1, v2),
             mesh_2.arrays["faces"], heat(errors_2, vmax=0.1))
