"""Rerun recordings, one `.rrd` file per stage and shape (docs/architecture.md, "Recordings").

Every stage of a job writes `recordings/<job_id>/<stage>-<part>.rrd` through its own
`RecordingStream` with `recording_id=<job_id>`, so the files of a job open together as
one recording (`fmgrasp view JOB`). Workers on other processes or hosts can write their
files independently; nothing is shared but the id.
"""

from __future__ import annotations

import collections
import contextlib
import re
import uuid
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

import numpy as np

from workers.jobs import validate_job_id
from workers.recent import recent

if TYPE_CHECKING:  # rerun loads in the tasks that log, not in every CLI command
    import rerun as rr

APPLICATION_ID = "fmgrasp"
_PART = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,80}$")


def recording_path(recordings_dir: Path, job_id: str, stage: str, part: str) -> Path:
    job_id = validate_job_id(job_id)
    name = f"{stage}-{part}"
    if not _PART.match(name):
        raise ValueError(f"invalid recording name {name!r}")
    return recordings_dir / job_id / f"{name}.rrd"


#: The recording streams of this process, one per job, most recent last. The Python SDK
#: never drops a stream (its batching threads live on after `disconnect`, rerun issue
#: #2116): a stream per stage file leaked two threads a task, 1,200 in a worker after
#: one Table I. A job's stream is reused for each of its files (`save` opens the next
#: one, and writes the recording's header into it); a few jobs' streams are kept.
_STREAMS: "collections.OrderedDict[str, rr.RecordingStream]" = collections.OrderedDict()
_MAX_STREAMS = 4


def _stream(job_id: str) -> tuple["rr.RecordingStream", bool]:
    """(the job's stream in this process, whether it is new); a dropped one's threads
    stay (see above): at most one pair per job."""
    import rerun as rr

    return recent(_STREAMS, job_id, lambda: rr.RecordingStream(APPLICATION_ID, recording_id=job_id), _MAX_STREAMS)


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
    rec, new = _stream(job_id)
    rec.save(str(tmp))
    rec.reset_time()  # a reused stream must not stamp this file with the last one's times
    try:
        # the blueprint goes into the first file of the job each process writes: sending
        # one makes a blueprint stream, which leaks like any other (the viewer opens a
        # job's files together, so one blueprint among them lays them all out)
        set_up(rec, blueprint=new)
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


def sweep(recordings_dir: Path, max_age_s: float = 3600.0) -> int:
    """Remove the temporary files of recordings whose writer was killed (older than
    max_age_s: a live writer's is being written now); returns how many."""
    import time

    d, n, now = Path(recordings_dir), 0, time.time()
    for tmp in d.glob("*/.*.rrd.*.tmp") if d.is_dir() else []:
        try:
            if now - tmp.stat().st_mtime > max_age_s:
                tmp.unlink()
                n += 1
        except FileNotFoundError:
            continue
    return n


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


def make_blueprint():
    """The layout a job's recording opens with: source | targets | match side by side,
    then transfer and the simulated trials, and the trials' success and slip over time."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(rrb.Spatial3DView(name="source", origin="/source"),
                           rrb.Spatial3DView(name="targets", origin="/target"),
                           rrb.Spatial3DView(name="match", origin="/match")),
            rrb.Horizontal(rrb.Spatial3DView(name="transfer", origin="/transfer"),
                           rrb.Spatial3DView(name="trials", origin="/eval"),
                           rrb.TimeSeriesView(name="success and slip", origin="/eval")),
        ),
        collapse_panels=True,
    )


def set_up(rec: rr.RecordingStream, blueprint: bool = True) -> None:
    """What every file of a job's recording carries: Z-up view coordinates at the root
    and at each view's root (the base frame is z up); and the blueprint if asked."""
    import rerun as rr

    from workers import entities

    for path in ("/", *(f"/{v}" for v in entities.VIEWS)):
        rec.log(path, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if blueprint:
        rec.send_blueprint(make_blueprint())


def job_recordings(recordings_dir: Path, job_id: str) -> list[Path]:
    job_id = validate_job_id(job_id)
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


def place(rec: rr.RecordingStream, path: str, ctx, column: str) -> None:
    """Put the piece rooted at `path` in its layout cell (entities.offset)."""
    import rerun as rr

    from workers import entities

    rec.log(path, rr.Transform3D(translation=entities.offset(ctx, column)), static=True)


def log_part_mesh(rec: rr.RecordingStream, path: str, vertices, faces, labels, part_names) -> None:
    """A mesh whose vertices carry dataset part ids, with the part names and colours as an
    annotation context (hovering a vertex shows its part)."""
    import rerun as rr

    from pipeline import objects

    colors = objects.part_colors(tuple(part_names))
    rec.log(path, rr.AnnotationContext([rr.AnnotationInfo(id=i, label=name, color=tuple(int(c) for c in colors[i]))
                                        for i, name in enumerate(part_names)]), static=True)
    rec.log(path, rr.Mesh3D(vertex_positions=np.asarray(vertices, np.float32),
                            triangle_indices=np.asarray(faces, np.uint32),
                            class_ids=np.asarray(labels, np.uint16)), static=True)


def log_shape_mesh(rec: rr.RecordingStream, ctx, mesh_artifact) -> None:
    """A job's mesh of one shape, its vertices' dataset parts shown (viewer only)."""
    from workers import entities

    a = mesh_artifact.arrays
    path = entities.mesh(ctx)
    place(rec, path, ctx, "mesh")
    log_part_mesh(rec, path, a["vertices"], a["faces"], a["gt_part"], mesh_artifact.meta["part_names"])


def log_segments(rec: rr.RecordingStream, ctx, mesh_artifact, seg) -> None:
    from workers import entities

    a = mesh_artifact.arrays
    path = entities.segments(ctx)
    place(rec, path, ctx, "segments")
    log_mesh(rec, path, a["vertices"], a["faces"], palette(seg.n_segments)[seg.labels])


def log_region(rec: rr.RecordingStream, ctx, mesh_artifact, mask: np.ndarray) -> None:
    from workers import entities

    a = mesh_artifact.arrays
    path = entities.region(ctx)
    place(rec, path, ctx, "region")
    highlight = np.where(np.asarray(mask)[:, None], [230, 40, 40], [190, 190, 190]).astype(np.uint8)
    log_mesh(rec, path, a["vertices"], a["faces"], highlight)


def log_match(rec: rr.RecordingStream, ctx, mesh_1, mesh_2, p2p_21: np.ndarray) -> None:
    """The source coloured by position, and the target coloured through the map."""
    from workers import entities

    v1, v2 = mesh_1.arrays["vertices"], mesh_2.arrays["vertices"]
    colors_1 = position_colors(v1)
    for path, column, v, f, c in ((entities.match_source(ctx), "match_source", v1, mesh_1.arrays["faces"], colors_1),
                                  (entities.match_target_colored(ctx), "match_target", v2, mesh_2.arrays["faces"],
                                   colors_1[np.asarray(p2p_21)])):
        place(rec, path, ctx, column)
        log_mesh(rec, path, v, f, c)


def log_match_error(rec: rr.RecordingStream, ctx, mesh_1, mesh_2, errors_2: np.ndarray) -> None:
    from workers import entities

    path = entities.match_error(ctx)
    place(rec, path, ctx, "match_error")
    log_mesh(rec, path, mesh_2.arrays["vertices"], mesh_2.arrays["faces"], heat(errors_2, vmax=0.1))


# --------------------------------------------------------------------------- grasps


_BOX_EDGES = np.array([[0, 1], [1, 3], [3, 2], [2, 0], [4, 5], [5, 7], [7, 6], [6, 4],
                       [0, 4], [1, 5], [2, 6], [3, 7]])


def gripper_segments(frame_from_tcp: np.ndarray, opening: float) -> np.ndarray:
    """(60, 2, 3) float32: the 12 edges of each of the gripper's 5 boxes (palm, jaws,
    fingers at `opening`) at one tcp pose, for LineStrips3D."""
    from pipeline.grasp import GRIPPER

    T = np.asarray(frame_from_tcp, dtype=np.float64)
    corners = []
    for box in GRIPPER.boxes(float(np.clip(opening, 0.0, GRIPPER.stroke))).values():
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        c = np.asarray(box.centre) + signs * np.asarray(box.half)
        corners.append(c[_BOX_EDGES])
    local = np.concatenate(corners)  # (60, 2, 3)
    return (local @ T[:3, :3].T + T[:3, 3]).astype(np.float32)


def log_grasps(rec: rr.RecordingStream, path: str, frame_from_tcp: np.ndarray, openings, scores=None,
               color=None, radius: float = 0.0004) -> None:
    """Gripper wireframes at each pose, coloured by score (viridis, best = yellow) or
    one colour; each grasp its own child entity `<path>/<rank>`."""
    import rerun as rr

    poses = np.asarray(frame_from_tcp, dtype=np.float64).reshape(-1, 4, 4)
    openings = np.broadcast_to(np.asarray(openings, dtype=np.float64), (len(poses),))
    if scores is not None and len(poses):
        s = np.asarray(scores, dtype=np.float64)
        colors = heat(s - s.min(), vmax=float(np.ptp(s)) or 1.0)
    else:
        colors = np.tile(np.asarray(color if color is not None else [240, 240, 240], np.uint8), (len(poses), 1))
    for i, (T, w, c) in enumerate(zip(poses, openings, colors)):
        rec.log(f"{path}/{i:02d}", rr.LineStrips3D(gripper_segments(T, w), colors=[c], radii=radius), static=True)


# --------------------------------------------------------------------------- trials


def log_trial(rec: rr.RecordingStream, ctx, instance, outcome) -> None:
    """One simulated trial on the `sim_time` timeline: the true object moving, the
    gripper's wireframe at its opening, and success and slip as scalars at the end of
    each test; a failed trial's reason as text."""
    import rerun as rr

    from workers import entities

    root = entities.eval_root(ctx)
    place(rec, root, ctx, "eval")
    rec.log(f"{root}/summary", rr.TextLog(
        f"{outcome.robot}: lift {outcome.lift}, rotate {outcome.rotate}, shake {outcome.shake}, part {outcome.part}"
        + (f" ({outcome.failure})" if outcome.failure else "")), static=True)
    t = outcome.trajectory
    if not len(t.times):
        return
    if instance is not None:
        log_part_mesh(rec, f"{root}/object", instance.mesh.vertices, instance.mesh.faces, instance.labels,
                      instance.part_names)
    phases = t.phases
    for i, time_s in enumerate(t.times):
        rec.set_time("sim_time", duration=float(time_s))
        T = t.base_from_object[i]
        rec.log(f"{root}/object", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        rec.log(f"{root}/gripper", rr.LineStrips3D(gripper_segments(t.base_from_tcp[i], t.opening[i]),
                                                   colors=[[230, 230, 230]], radii=0.0005))
        if i == 0 or phases[i] != phases[i - 1]:
            rec.log(f"{root}/phase", rr.TextLog(phases[i]))
    end = float(t.times[-1])
    rec.set_time("sim_time", duration=end)
    for test in ("lift", "rotate", "shake"):
        rec.log(f"{root}/success/{test}", rr.Scalars(float(getattr(outcome, test))))
        slip = outcome.slip.get(test) or {}
        if slip.get("mm") is not None:
            rec.log(f"{root}/slip_mm/{test}", rr.Scalars(float(slip["mm"])))
    rec.reset_time()
