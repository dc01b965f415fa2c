"""Reading and writing users' triangle meshes (.obj, .ply, .stl, .off), vertex order kept.

    V, F = read_mesh("bunny.off")        # (n, 3) float64, (m, 3) int64, as in the file
    write_mesh("out.ply", V, F)

The file's vertex order is a user's ground truth (vertex i of one file is vertex i of the
other), so nothing here reorders, merges or drops vertices: polygons are split into
triangle fans, and that is all. Checking and repairing is `pipeline.objects.user`'s and
`pipeline.match.laplacian.validate_mesh`'s work, after reading.

OBJ and OFF are parsed here (their loaders elsewhere split vertices by texture
coordinate or drop unreferenced ones); PLY and STL are read by trimesh with processing
off. STL stores three vertices per triangle, so a .stl comes back with duplicated
vertices; the caller's repair merges them (and says so).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pipeline.errors import InvalidInputError

SUFFIXES = (".obj", ".ply", ".stl", ".off")

__all__ = ["SUFFIXES", "read_mesh", "write_mesh"]


def _fan(polygon: list[int]) -> list[list[int]]:
    return [[polygon[0], polygon[i], polygon[i + 1]] for i in range(1, len(polygon) - 1)]


def _parse_obj(text: str, name: str) -> tuple[np.ndarray, np.ndarray]:
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            try:
                verts.append([float(x) for x in parts[1:4]])
            except ValueError:
                raise InvalidInputError(f"{name}: line {lineno}: a vertex needs three numbers, got {line.strip()!r}") from None
            if len(verts[-1]) != 3:
                raise InvalidInputError(f"{name}: line {lineno}: a vertex needs three numbers, got {line.strip()!r}")
        elif parts[0] == "f":
            try:
                # "f 1/2/3 4//6 -1": the vertex index is before the first slash; negative counts back
                idx = [int(p.split("/")[0]) for p in parts[1:]]
            except ValueError:
                raise InvalidInputError(f"{name}: line {lineno}: bad face {line.strip()!r}") from None
            if len(idx) < 3:
                raise InvalidInputError(f"{name}: line {lineno}: a face needs at least three vertices")
            n = len(verts)
            faces += _fan([i - 1 if i > 0 else n + i for i in idx])
    return np.asarray(verts, dtype=np.float64).reshape(-1, 3), np.asarray(faces, dtype=np.int64).reshape(-1, 3)


def _parse_off(text: str, name: str) -> tuple[np.ndarray, np.ndarray]:
    # comments start with '#'; the header may share its line with the counts ("OFF 8 12 0")
    tokens = " ".join(line.split("#", 1)[0] for line in text.splitlines()).split()
    if not tokens or not tokens[0].upper().endswith("OFF"):
        raise InvalidInputError(f"{name}: not an OFF file (no 'OFF' header)")
    if tokens[0].upper() != "OFF":
        raise InvalidInputError(f"{name}: {tokens[0]} (colours, normals or 4-D) is not supported; plain OFF only")
    try:
        n_v, n_f = int(tokens[1]), int(tokens[2])
        pos = 4
        V = np.asarray(tokens[pos:pos + 3 * n_v], dtype=np.float64)
        if len(V) != 3 * n_v:
            raise ValueError
        pos += 3 * n_v
        faces: list[list[int]] = []
        for _ in range(n_f):
            k = int(tokens[pos])
            poly = [int(t) for t in tokens[pos + 1:pos + 1 + k]]
            if k < 3 or len(poly) != k:
                raise ValueError
            faces += _fan(poly)
            pos += 1 + k  # a face line may carry colour values after its indices: not supported
    except (ValueError, IndexError):
        raise InvalidInputError(f"{name}: truncated or malformed OFF (header says {tokens[1:3]} vertices/faces)") from None
    return V.reshape(-1, 3), np.asarray(faces, dtype=np.int64).reshape(-1, 3)


def _read_trimesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    try:
        loaded = trimesh.load(path, process=False, force="mesh")
    except Exception as e:  # trimesh raises many kinds on a bad file; all mean "not a mesh"
        # a KeyError is a missing element or property (a .ply vertex without its y): say so,
        # not "KeyError: 'y'"
        why = f"it lacks {e}" if isinstance(e, KeyError) else f"{type(e).__name__}: {e}"
        raise InvalidInputError(f"{path.name}: not a readable {path.suffix} mesh ({why})") from None
    V = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    F = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    return V, F


def existing_file(path, option: str = "") -> Path:
    """path, or InvalidInputError naming it (after `option`, e.g. "--truth") where it is
    missing or not a file."""
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(f"{option + ' ' if option else ''}{path}: "
                                + ("no such file" if not path.exists() else "not a file"))
    return path


def read_mesh(path: os.PathLike | str) -> tuple[np.ndarray, np.ndarray]:
    """(V (n, 3) float64, F (m, 3) int64) from a .obj, .ply, .stl or .off file, in the
    file's vertex order; polygons split into fans.

    Raises InvalidInputError for a missing or unreadable file, an unknown suffix, a file
    that is not a mesh of that format, or one without vertices or faces. Values are not
    checked here (NaN, faces out of range, ...): see `pipeline.objects.user.prepare_mesh`.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise InvalidInputError(f"{path.name}: unsupported mesh format {suffix or '(no suffix)'!r}; "
                                f"valid: {', '.join(SUFFIXES)}")
    existing_file(path)
    if path.stat().st_size == 0:
        raise InvalidInputError(f"{path.name}: empty file")
    if suffix in (".obj", ".off"):
        try:
            text = path.read_text(errors="strict")
        except UnicodeDecodeError:
            raise InvalidInputError(f"{path.name}: not a text {suffix} file") from None
        except OSError as e:
            raise InvalidInputError(f"{path}: cannot read: {e.strerror or e}") from None
        V, F = (_parse_obj if suffix == ".obj" else _parse_off)(text, path.name)
    else:
        V, F = _read_trimesh(path)
    if len(V) == 0:
        raise InvalidInputError(f"{path.name}: no vertices (empty, or not a {suffix} mesh)")
    if len(F) == 0:
        raise InvalidInputError(f"{path.name}: {len(V)} vertices but no faces (a point cloud is not a mesh)")
    return V, F


def write_mesh(path: os.PathLike | str, V: np.ndarray, F: np.ndarray) -> None:
    """Write a triangle mesh by suffix (.obj, .ply, .stl, .off), vertex order kept."""
    import trimesh

    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise InvalidInputError(f"{path.name}: unsupported mesh format; valid: {', '.join(SUFFIXES)}")
    trimesh.Trimesh(np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64), process=False).export(path)
