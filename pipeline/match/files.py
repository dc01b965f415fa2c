"""Correspondence between two mesh files, maps in the files' own vertex order
(`fmgrasp correspond`; docs/architecture.md, "Matching users' files").

    result = correspond_files("a.off", "b.off", "fm")
    result.p2p_21          # (n_B,) vertex of A matched to each vertex of B, file indices
    result.save("maps.npz")

Before matching, each file is repaired where that is safe and says so (`notes`):
exactly duplicated vertices merged, degenerate and repeated faces dropped, small pieces
(< 1 % of the area) dropped, winding made consistent and outward (the orientation term
reads the normals), non-manifold edges kept (the tufted Laplacian handles them), and a
mesh above MAX_MATCH_VERTICES simplified by quadric decimation for matching. Refused:
NaN coordinates, faces out of range, pieces of comparable size (which piece matches
which is not a correspondence question). The maps are lifted back to every vertex of
the files: a vertex that was merged, dropped or simplified away takes the map of the
nearest matched vertex, so `p2p_12` has one entry per vertex of A and `p2p_21` one per
vertex of B.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline import meshrepair
from pipeline.atomicfile import save_npz
from pipeline.errors import InvalidInputError
from pipeline.match import Correspondence, correspond

log = logging.getLogger(__name__)

#: Bump when a repair or the lifting changes its output for the same input.
VERSION = 1

#: Above this many vertices a file is simplified for matching: 100 eigenpairs of a
#: 40,000-vertex Laplacian took minutes here, and 10,000 vertices resolve every part
#: the maps are used for; the maps are lifted back to all vertices.
MAX_MATCH_VERTICES = 10_000

#: Above this many vertices of B, --truth scores a fixed random sample of them (seed 0):
#: each distinct vertex costs one heat-method solve on A.
TRUTH_SAMPLES = 3000

__all__ = ["MAX_MATCH_VERTICES", "FileCorrespondence", "MatchShape", "correspond_files", "correspond_shapes",
           "prepare_for_match", "read_files", "read_truth", "truth_error"]


@dataclass(frozen=True)
class MatchShape:
    """A file's mesh as matched.

    vertices, faces : (n', 3) float64, (m', 3) int64, what the matcher sees
    from_file       : (n,) int64, each file vertex's matched vertex (nearest when it was
                      merged, dropped or simplified away)
    to_file         : (n',) int64, each matched vertex's file vertex (itself, or the
                      nearest file vertex after simplification)
    notes           : the repairs made, one line each
    """

    vertices: np.ndarray
    faces: np.ndarray
    from_file: np.ndarray
    to_file: np.ndarray
    notes: tuple[str, ...]
    file_vertices: np.ndarray
    file_faces: np.ndarray


def prepare_for_match(V, F, name: str = "mesh", max_vertices: int = MAX_MATCH_VERTICES) -> MatchShape:
    """The repairs above on one file's (V (n, 3), F (m, 3)); InvalidInputError if refused."""
    from scipy.spatial import cKDTree

    V0, F0 = meshrepair.check_values(V, F, name)
    if len(F0) == 0:
        raise InvalidInputError(f"{name}: no faces")
    F, to_first, notes = meshrepair.clean_faces(V0, F0, name)
    F, piece_notes, n_piece_vertices = meshrepair.keep_main_piece(
        V0, F, name, "match one piece against one piece (split the file, or keep the piece you mean)")
    V1, F1, kept, dropped = meshrepair.compact(V0, F, to_first)
    dropped -= n_piece_vertices  # the file's own unreferenced vertices; the piece note names the others
    notes += piece_notes + ([f"dropped {dropped} unreferenced vertices"] if dropped > 0 else [])
    n_nonmanifold = int((meshrepair.edge_use(F1, len(V1)) > 2).sum())
    if n_nonmanifold:
        notes.append(f"{n_nonmanifold} non-manifold edges kept: the tufted Laplacian handles them")
    else:
        F1, winding = meshrepair.orient_outward_consistent(V1, F1, name)
        notes += winding
    # each kept vertex's file vertex: the first file vertex mapped onto it
    to_file = np.full(len(V1), -1, dtype=np.int64)
    order = np.flatnonzero(kept >= 0)
    to_file[kept[order[::-1]]] = order[::-1]
    if len(V1) > max_vertices:
        import open3d as o3d

        om = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V1), o3d.utility.Vector3iVector(F1.astype(np.int32)))
        target_faces = int(2 * max_vertices)
        om = om.simplify_quadric_decimation(target_number_of_triangles=target_faces)
        om.remove_unreferenced_vertices()
        V2, F2 = np.asarray(om.vertices, dtype=np.float64), np.asarray(om.triangles, dtype=np.int64)
        notes.append(f"{len(V1):,} vertices simplified to {len(V2):,} for matching (maps lifted back to every vertex)")
        to_file = to_file[cKDTree(V1).query(V2)[1]]
        V1, F1 = V2, F2
        kept = np.full(len(V0), -1, dtype=np.int64)
    # every file vertex without a matched vertex of its own takes the nearest one
    from_file = kept.copy()
    lost = from_file < 0
    if lost.any():
        from_file[lost] = cKDTree(V1).query(V0[lost])[1]
    return MatchShape(V1, F1, from_file, to_file, tuple(notes), V0, F0)


@dataclass(frozen=True)
class FileCorrespondence:
    """A correspondence in the files' vertex order.

    p2p_12 : (n_A,) int64, vertex of B matched to each vertex of A
    p2p_21 : (n_B,) int64, vertex of A matched to each vertex of B
    C_12   : (k2, k1) functional map between the matched meshes' bases, or None
    """

    method: str
    p2p_12: np.ndarray
    p2p_21: np.ndarray
    C_12: np.ndarray | None
    params: dict
    timings: dict
    notes_1: tuple[str, ...]
    notes_2: tuple[str, ...]
    shapes: tuple[MatchShape, MatchShape] = field(repr=False)

    def save(self, path: os.PathLike | str) -> None:
        """maps.npz: p2p_12, p2p_21, C_12 (if any), and the parameters used as JSON."""
        import json

        arrays = {"p2p_12": self.p2p_12, "p2p_21": self.p2p_21,
                  "params": np.array(json.dumps({"method": self.method, **self.params}, sort_keys=True))}
        if self.C_12 is not None:
            arrays["C_12"] = self.C_12
        save_npz(path, arrays)


def lift(result: Correspondence, shape_1: MatchShape, shape_2: MatchShape) -> tuple[np.ndarray, np.ndarray]:
    """The matched meshes' maps as maps between the files' vertices (p2p_12, p2p_21)."""
    p2p_12 = shape_2.to_file[result.p2p_12[shape_1.from_file]]
    p2p_21 = shape_1.to_file[result.p2p_21[shape_2.from_file]]
    return p2p_12.astype(np.int64), p2p_21.astype(np.int64)


def read_files(path_1, path_2, max_vertices: int = MAX_MATCH_VERTICES) -> tuple[MatchShape, MatchShape]:
    """Read two mesh files (pipeline.meshio) and repair each for matching
    (`prepare_for_match`): the cheap half of `correspond_files`, so that a caller can
    check what depends on the files (a --truth's length) before the match runs."""
    from pipeline.meshio import read_mesh

    shapes = []
    for label, path in (("A", path_1), ("B", path_2)):
        V, F = read_mesh(path)
        shapes.append(prepare_for_match(V, F, Path(path).name, max_vertices))
        for note in shapes[-1].notes:  # as they are made: matching may take a while after
            log.info("%s: %s", label, note)
    return shapes[0], shapes[1]


def correspond_shapes(s1: MatchShape, s2: MatchShape, method: str = "fm", *, threads: int = 1,
                      **params) -> FileCorrespondence:
    """Correspond A (the source, shape 1) to B (shape 2) with `pipeline.match.correspond`
    (`threads` as there) and lift the maps to the files' vertices."""
    try:
        result = correspond(s1.vertices, s1.faces, s2.vertices, s2.faces, method, threads=threads, **params)
    except InvalidInputError as e:  # counts in the message are the matched meshes': say so
        changed = [f"{label} {len(s.vertices):,} of the file's {len(s.file_vertices):,}"
                   for label, s in (("A", s1), ("B", s2)) if len(s.vertices) != len(s.file_vertices)]
        if changed:
            raise InvalidInputError(f"{e} (vertices matched after the repairs: {', '.join(changed)})") from None
        raise
    p2p_12, p2p_21 = lift(result, s1, s2)
    return FileCorrespondence(result.method, p2p_12, p2p_21, result.C_12, result.params, result.timings,
                              s1.notes, s2.notes, (s1, s2))


def correspond_files(path_1, path_2, method: str = "fm", *, max_vertices: int = MAX_MATCH_VERTICES,
                     threads: int = 1, **params) -> FileCorrespondence:
    """`read_files` then `correspond_shapes`: two mesh files, repaired, corresponded, the
    maps in the files' vertex order."""
    s1, s2 = read_files(path_1, path_2, max_vertices)
    return correspond_shapes(s1, s2, method, threads=threads, **params)


def read_truth(path, n_2: int, n_1: int, one_based: bool) -> np.ndarray:
    """(n_2,) int64 from a text file of one A-vertex index per vertex of B (one column,
    or all on one line; integral floats such as "12.0", which some tools write, are read as integers)."""
    import warnings

    try:
        with warnings.catch_warnings():  # an empty file: numpy warns, the count below says it
            warnings.simplefilter("ignore", UserWarning)
            raw = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as e:
        raise InvalidInputError(f"--truth {path}: cannot read numbers ({str(e).rstrip('.')})") from None
    if raw.shape[0] > 1 and raw.shape[1] != 1:  # one column, or the indices on one line
        raise InvalidInputError(f"--truth {path}: {raw.shape[1]} columns; one index a line, one line per vertex of B")
    raw = raw.ravel()
    if not np.isfinite(raw).all() or (raw != np.round(raw)).any():
        bad = raw[~np.isfinite(raw) | (raw != np.round(raw))][0]
        raise InvalidInputError(f"--truth {path}: vertex indices must be integers, got {bad:g}")
    if raw.shape != (n_2,):
        raise InvalidInputError(f"--truth {path}: {raw.size} indices for {n_2} vertices of B (one per vertex)")
    values = raw.astype(np.int64) - (1 if one_based else 0)
    if values.min() < 0 or values.max() >= n_1:
        raise InvalidInputError(f"--truth {path}: indices must lie in {int(one_based)}..{n_1 - 1 + int(one_based)} "
                                f"({'1' if one_based else '0'}-based; --one-based says which), got "
                                f"{values.min() + one_based}..{values.max() + one_based}")
    return values


def truth_error(result: FileCorrespondence, truth_21: np.ndarray) -> float:
    """Mean geodesic error on A of p2p_21 against the true map, / sqrt(area of A), on A's
    matched mesh (the Princeton protocol of Kim et al. 2011); over a fixed sample of
    TRUTH_SAMPLES vertices of B when B has more."""
    from pipeline.match.metrics import SourceGeodesics

    s1 = result.shapes[0]
    geo = SourceGeodesics(s1.vertices, s1.faces)
    truth_21 = np.asarray(truth_21, dtype=np.int64)
    j = np.arange(len(truth_21))
    if len(j) > TRUTH_SAMPLES:  # one heat solve per distinct vertex: a fixed sample of B's vertices
        j = np.sort(np.random.default_rng(0).choice(len(j), TRUTH_SAMPLES, replace=False))
    d = geo.pairs(s1.from_file[result.p2p_21[j]], s1.from_file[truth_21[j]])
    return float(d.mean() / geo.sqrt_area)
