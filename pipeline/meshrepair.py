"""Repairs of users' triangle meshes that keep track of the file's vertices
(docs/architecture.md, "User objects"); shared by importing an object
(pipeline.objects.user) and matching two files (pipeline.match.files).

Every repair that removes or merges vertices returns how the file's vertices map onto
what remains, so that labels, ground truth and output maps stay in the file's vertex
order. Each function is pure and returns notes (one line per repair made) for the user.
"""

from __future__ import annotations

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.geometry import face_areas

#: Bump when a repair changes its output for the same input.
VERSION = 1

#: A piece with less than this share of the surface area is dropped as debris.
DEBRIS_AREA_FRACTION = 0.01

__all__ = ["DEBRIS_AREA_FRACTION", "check_values", "clean_faces", "keep_main_piece", "compact", "edge_use",
           "orient_outward_consistent"]


def check_values(V: np.ndarray, F: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(V float64 (n, 3), F int64 (m, 3)), or InvalidInputError for NaN/inf coordinates
    or faces that index missing vertices (nothing safe to repair: the file is wrong)."""
    V = np.asarray(V, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    bad = ~np.isfinite(V).all(1)
    if bad.any():
        k = int(bad.sum())
        raise InvalidInputError(f"{name}: {k} {'vertex has' if k == 1 else 'vertices have'} NaN or infinite "
                                f"coordinates (first: vertex {int(np.flatnonzero(bad)[0])})")
    if F.size and (F.min() < 0 or F.max() >= len(V)):
        raise InvalidInputError(f"{name}: faces index vertices outside 0..{len(V) - 1} "
                                f"(min {int(F.min())}, max {int(F.max())})")
    return V, F


def _drop_degenerate(F: np.ndarray) -> tuple[np.ndarray, int]:
    bad = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 0] == F[:, 2])
    return F[~bad], int(bad.sum())


def clean_faces(V: np.ndarray, F: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Degenerate and repeated faces dropped, exactly duplicated vertices merged onto
    their first occurrence (STL stores three per triangle).

    returns (F (m', 3) on the file's vertex indices, to_first (n,) each file vertex's
             representative, notes)
    """
    notes: list[str] = []
    F, n_degenerate = _drop_degenerate(F)
    if n_degenerate:
        notes.append(f"dropped {n_degenerate} degenerate faces")
    _, first = np.unique(np.sort(F, axis=1), axis=0, return_index=True)
    if len(first) < len(F):
        notes.append(f"dropped {len(F) - len(first)} repeated faces")
        F = F[np.sort(first)]
    _, first_of, inverse = np.unique(V, axis=0, return_index=True, return_inverse=True)
    to_first = first_of[inverse.reshape(-1)]
    n_merged = int((to_first != np.arange(len(V))).sum())
    if n_merged:
        notes.append(f"merged {n_merged} duplicated vertices")
        F, _ = _drop_degenerate(to_first[F])
    if len(F) == 0:
        raise InvalidInputError(f"{name}: no faces left after dropping degenerate ones")
    return F, to_first, notes


def keep_main_piece(V: np.ndarray, F: np.ndarray, name: str, why: str) -> tuple[np.ndarray, list[str], int]:
    """The faces of the one piece that matters: pieces under DEBRIS_AREA_FRACTION of the
    area are dropped (with a note); two or more larger pieces are refused, `why` saying
    what needs one piece. Returns (F', notes, how many vertices only the dropped pieces
    used: the note names them, so a caller's count of unreferenced vertices leaves them out)."""
    from pipeline.meshops import connected_faces

    comp = connected_faces(F, len(V))
    if comp.max() == 0:
        return F, [], 0
    area = np.bincount(comp, weights=face_areas(V, F))
    share = area / area.sum()
    big = np.flatnonzero(share >= DEBRIS_AREA_FRACTION)
    if len(big) > 1:
        shares = ", ".join(f"{100 * s:.0f} %" for s in sorted(share[big], reverse=True)[:4])
        raise InvalidInputError(f"{name}: the mesh is in {len(area)} pieces ({len(big)} of them at least "
                                f"{100 * DEBRIS_AREA_FRACTION:.0f} % of the area: {shares}); {why}")
    kept = F[comp == big[0]]
    n_piece_vertices = len(np.unique(F)) - len(np.unique(kept))
    n = len(area) - 1
    return kept, [f"dropped {n} small piece{'s' * (n != 1)} ({100 * (1 - share[big[0]]):.2f} % of the area, "
                  f"{n_piece_vertices} vertices)"], n_piece_vertices


def compact(V: np.ndarray, F: np.ndarray, to_first: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Unreferenced vertices dropped. returns (V', F' on V', kept (n,) each file vertex's
    index in V' or -1, how many vertices were dropped besides merged duplicates)."""
    n0 = len(V)
    used = np.zeros(n0, dtype=bool)
    used[F.reshape(-1)] = True
    index = np.full(n0, -1, dtype=np.int64)
    index[used] = np.arange(int(used.sum()))
    n_merged = int((to_first != np.arange(n0)).sum())
    return V[used], index[F], index[to_first], int(n0 - used.sum()) - n_merged


def edge_use(F: np.ndarray, n: int) -> np.ndarray:
    """How many faces use each undirected edge."""
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    return np.unique(e[:, 0] * n + e[:, 1], return_counts=True)[1]


def orient_outward_consistent(V: np.ndarray, F: np.ndarray, name: str) -> tuple[np.ndarray, list[str]]:
    """Faces wound consistently and, on a closed surface, outward: the normals decide
    the functional map's orientation term and the simulation's inside."""
    from pipeline.geometry import is_closed, is_winding_consistent, signed_volume

    notes = []
    if not is_winding_consistent(F):
        import trimesh

        tm = trimesh.Trimesh(V, F, process=False)
        trimesh.repair.fix_winding(tm)
        F = np.asarray(tm.faces, dtype=np.int64)
        if not is_winding_consistent(F):
            raise InvalidInputError(f"{name}: face winding cannot be made consistent (a non-orientable surface?)")
        notes.append("made the face winding consistent")
    if is_closed(F) and signed_volume(V, F) < 0:
        F = np.ascontiguousarray(F[:, ::-1])
        notes.append("faces wound inward: turned outward")
    return F, notes
