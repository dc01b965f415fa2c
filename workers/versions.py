"""The versions that change results and so enter every artifact key (DESIGN §3)."""

from __future__ import annotations

import functools
from importlib import metadata

# Libraries whose upgrade may change a stage's numbers: every one whose output ends up in
# an artifact (geodesics: potpourri3d; the mesh stage's booleans: manifold3d; the
# dataset's marching cubes: scikit-image).
_LIBRARIES = ("numpy", "scipy", "scikit-learn", "open3d", "pybullet", "trimesh", "robust-laplacian", "pycpd",
              "potpourri3d", "manifold3d", "scikit-image")


@functools.lru_cache(maxsize=1)
def environment_versions() -> dict[str, str | int]:
    from pipeline.objects import DATASET_VERSION

    out: dict[str, str | int] = {"dataset": DATASET_VERSION}
    try:  # the scene (robot, gripper, camera, protocol constants), once perception exists
        from pipeline.sim import SIM_VERSION

        out["sim"] = SIM_VERSION
    except ImportError:
        pass
    for lib in _LIBRARIES:
        try:
            out[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            out[lib] = "absent"
    return out
