"""Rerun recordings, one `.rrd` file per stage and shape (DESIGN §5).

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
