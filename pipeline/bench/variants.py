"""Matching benchmark pairs across objects of one kind: the base object's model (shape 1)
against deformation k of one of its variants (shape 2), which shares the base's template,
so vertex ground truth is exact (`fmgrasp bench match --targets variants`).

    pair = variant_pair("teddy-b", 2)    # teddy d0 -> teddy-b d2, both remeshed
"""

from __future__ import annotations

import numpy as np

from pipeline.bench.match import Pair
from pipeline.errors import InvalidInputError, UnknownNameError


def variant_pair(name: str, deformation: int, n_vertices: int = 3000, *, seed: int = 0) -> Pair:
    """The base's deformation 0 vs the variant `name`'s `deformation` (0-4), each remeshed
    independently (the source exactly as `dataset_pair` remeshes it, so every pair of one
    base shares the source mesh)."""
    from pipeline import objects
    from pipeline.remesh import remesh

    if name not in objects.VARIANT_NAMES:
        raise UnknownNameError("variant", name, objects.VARIANT_NAMES)
    if not isinstance(deformation, (int, np.integer)) or not 0 <= deformation < objects.N_DEFORMATIONS:
        raise InvalidInputError(f"deformation must lie in [0, {objects.N_DEFORMATIONS - 1}], got {deformation!r}")
    base = objects.base_object(name)
    inst_0 = objects.load_object(base, 0)
    source, t1 = remesh(inst_0.mesh, n_vertices, seed=seed)
    target, t2 = remesh(objects.load_object(name, int(deformation)).mesh, n_vertices, seed=seed + 1 + int(deformation))
    return Pair(name, int(deformation), source, t1, target, t2, inst_0)
