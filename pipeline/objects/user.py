"""A user's own object: meshes from files made into an `ObjectInstance` per deformation,
checked and, where it is safe, repaired (docs/architecture.md, "User objects").

    mesh, notes, kept = prepare_mesh(V, F, units="mm", name="model.ply")
    labels, part_names = parse_labels(text, n_vertices=len(V))

What is repaired (each with a note the CLI prints): exactly duplicated vertices merged
(STL stores three per triangle), unreferenced vertices dropped, degenerate and repeated
faces dropped, small pieces (< 1 % of the area) dropped, holes closed by new faces over
their boundary loop, inconsistent or inward winding turned outward, the object moved to
rest on the table (z = 0, footprint centred). What is refused (InvalidInputError, the
CLI's exit 2): NaN/inf coordinates, faces indexing missing vertices, more than
MAX_VERTICES vertices, a size outside SIZE_RANGE_M after `units` (with the unit that
would fit, when one does), a mesh in pieces of comparable size, non-manifold edges,
holes that do not close, and self-intersections: the simulation's mass, inertia and
collision shape need one valid solid.

Repairs keep the vertex order of what remains (first occurrence of a merged vertex), and
`kept` maps each file vertex to its vertex in the result (-1 if dropped), so a labels
file written against the file's vertices still applies, and a deformed mesh with the
same vertex order as the model stays in correspondence (its ground truth).
"""

from __future__ import annotations

import numpy as np

from pipeline import meshrepair
from pipeline.errors import InvalidInputError
from pipeline.geometry import is_closed
from pipeline.types import Mesh

#: Bump when a repair or check changes its output for the same input.
VERSION = 1

#: More than this is refused (decimate first): the scan, the convex decomposition and
#: the exact self-intersection test all grow with it, and the job remeshes to 3000.
MAX_VERTICES = 200_000
#: The largest extent an object may have, in metres: the gripper opens 68 mm, the iiwa's
#: wrist camera scans from about 0.3 m, so anything outside this is a unit mistake.
SIZE_RANGE_M = (0.02, 0.6)
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}

__all__ = ["MAX_VERTICES", "SIZE_RANGE_M", "UNITS", "VERSION", "parse_labels", "prepare_mesh"]


def _fill_holes(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, int]:
    """Close every boundary loop by a fan from its first vertex (no new vertices, so the
    vertex order stands); (faces, loops closed). A loop is followed along the boundary's
    directed edges, so the new faces wind like their neighbours."""
    from pipeline.geometry import half_edges

    he = half_edges(F)  # (3m, 2) directed edges
    n = len(V)
    key = he[:, 0] * n + he[:, 1]
    boundary = he[~np.isin(he[:, 1] * n + he[:, 0], key)]
    if len(boundary) == 0:
        return F, 0
    # a boundary edge (a -> b) of the faces is traversed b -> a by the hole's cap
    nxt: dict[int, int] = {}
    for a, b in boundary:
        if b in nxt:  # a vertex where two holes touch: not a simple loop
            return F, -1
        nxt[int(b)] = int(a)
    new, loops = [], 0
    while nxt:
        start = next(iter(nxt))
        loop = [start]
        while True:
            v = nxt.pop(loop[-1], None)
            if v is None:
                return F, -1  # an open chain, not a loop
            if v == start:
                break
            loop.append(v)
        if len(loop) < 3:
            return F, -1
        new += [[loop[0], loop[i], loop[i + 1]] for i in range(1, len(loop) - 1)]
        loops += 1
    return np.vstack([F, np.asarray(new, dtype=np.int64)]), loops


def _suggest_units(extent_m: float, units: str) -> str:
    lo, hi = SIZE_RANGE_M
    raw = extent_m / UNITS[units]
    fits = [u for u, f in UNITS.items() if u != units and lo <= raw * f <= hi]
    # the likeliest first: the one nearest the middle of the range (log scale)
    fits.sort(key=lambda u: abs(np.log(raw * UNITS[u]) - np.log(np.sqrt(lo * hi))))
    return f"; it fits with --units {' or '.join(fits)}" if fits else ""


def prepare_mesh(V, F, *, units: str = "m", name: str = "mesh") -> tuple[Mesh, list[str], np.ndarray]:
    """A file's mesh made fit for a job, or refused.

    V, F  : (n, 3) float, (m, 3) int as read (`pipeline.meshio.read_mesh`)
    units : the file's unit, one of UNITS
    name  : the file's name, for messages
    returns (Mesh in metres resting on z = 0 with its footprint centred, the repair notes,
             kept (n,) int64: each file vertex's index in the Mesh, -1 if dropped)
    """
    if units not in UNITS:
        raise InvalidInputError(f"unknown units {units!r}; valid: {', '.join(UNITS)}")
    n0 = len(V)
    if n0 > MAX_VERTICES:
        raise InvalidInputError(f"{name}: {n0:,} vertices is more than {MAX_VERTICES:,}; decimate it first "
                                f"(jobs remesh to 3000 anyway)")
    V, F = meshrepair.check_values(V, F, name)
    F, to_first, notes = meshrepair.clean_faces(V, F, name)
    F, piece_notes, n_piece_vertices = meshrepair.keep_main_piece(
        V, F, name, "fmgrasp grasps one connected body: import the pieces as separate objects")
    V, F, kept, dropped = meshrepair.compact(V, F, to_first)
    dropped -= n_piece_vertices  # the file's own unreferenced vertices; the piece note names the others
    notes += piece_notes + ([f"dropped {dropped} unreferenced vertices"] if dropped > 0 else [])
    n = len(V)
    n_nonmanifold = int((meshrepair.edge_use(F, n) > 2).sum())
    if n_nonmanifold:
        raise InvalidInputError(f"{name}: {n_nonmanifold} non-manifold edges (used by more than two faces); "
                                f"the simulation needs one valid solid")
    if not is_closed(F):
        F, loops = _fill_holes(V, F)
        if loops < 0 or not is_closed(F):
            raise InvalidInputError(f"{name}: not watertight, and its holes are not simple loops that can be capped; "
                                    f"close it in a mesh editor first")
        notes.append(f"not watertight: closed {loops} hole{'s' * (loops != 1)} with new faces")
    F, winding_notes = meshrepair.orient_outward_consistent(V, F, name)
    notes += winding_notes
    V = V * UNITS[units]
    extent = float((V.max(0) - V.min(0)).max())
    lo, hi = SIZE_RANGE_M
    if not lo <= extent <= hi:
        raise InvalidInputError(f"{name}: {extent:.4g} m across in {units}, outside {lo}-{hi} m that the gripper "
                                f"and the camera handle{_suggest_units(extent, units)}")
    from pipeline.objects.validate import self_intersections

    crossing = self_intersections(V, F)
    if len(crossing):
        raise InvalidInputError(f"{name}: self-intersecting ({len(crossing)} pairs of faces cross, e.g. faces "
                                f"{int(crossing[0, 0])} and {int(crossing[0, 1])}); the simulation needs one valid solid")
    lo_xyz, hi_xyz = V.min(0), V.max(0)
    V = V - np.array([(lo_xyz[0] + hi_xyz[0]) / 2, (lo_xyz[1] + hi_xyz[1]) / 2, lo_xyz[2]])
    return Mesh(V, F), notes, kept


def parse_labels(text: str, n_vertices: int, name: str = "labels") -> tuple[np.ndarray, tuple[str, ...]]:
    """Per-vertex part labels from a text file: one token per vertex of the model file,
    whitespace-separated, either all integers (0 = no part, k >= 1 = part "part<k>") or
    all names ("body" = no part).

    returns (labels (n_vertices,) int16 into part_names, part_names with "body" first)
    """
    tokens = text.split()
    if len(tokens) != n_vertices:
        raise InvalidInputError(f"{name}: {len(tokens)} labels for {n_vertices} model vertices (one per vertex)")
    if all(t.lstrip("-").isdigit() for t in tokens):
        ints = np.asarray([int(t) for t in tokens], dtype=np.int64)
        if ints.min() < 0:
            raise InvalidInputError(f"{name}: integer labels are >= 0 (0 = no part)")
        present = [int(k) for k in np.unique(ints) if k > 0]
        part_names = ("body", *[f"part{k}" for k in present])
        lookup = {0: 0, **{k: i + 1 for i, k in enumerate(present)}}
        labels = np.asarray([lookup[int(k)] for k in ints], dtype=np.int16)
    else:
        names = [t for t in dict.fromkeys(tokens) if t != "body"]
        if any(t.lstrip("-").isdigit() for t in names):
            raise InvalidInputError(f"{name}: labels mix integers and names; use one or the other")
        part_names = ("body", *names)
        lookup = {p: i for i, p in enumerate(part_names)}
        labels = np.asarray([lookup[t] for t in tokens], dtype=np.int16)
    if len(part_names) > 64:
        raise InvalidInputError(f"{name}: {len(part_names) - 1} parts; at most 63")
    return labels, part_names
