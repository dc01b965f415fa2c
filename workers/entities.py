"""Every Rerun entity path fmgrasp writes, in one place (docs/architecture.md, "Recordings").

A path starts with the role of the shape it shows: `source/...` for the model object
(deformation 0, scanned once per job), `target/d<K>/t<T>/...` for deformation K in
trial T; stages that compare the two start with the stage and method
(`match/<method>/d<K>/t<T>/...`).
"""

from __future__ import annotations


def role(role_name: str, deformation: int = 0, trial: int = 0) -> str:
    if role_name == "source":
        return "source"
    if role_name == "target":
        return f"target/d{int(deformation)}/t{int(trial)}"
    raise ValueError(f"role must be 'source' or 'target', got {role_name!r}")


def mesh(role_path: str) -> str:
    return f"{role_path}/mesh"


def segments(role_path: str) -> str:
    return f"{role_path}/segments"


def region(role_path: str) -> str:
    return f"{role_path}/segments/region"


def scan_view(role_path: str, view: int) -> str:
    return f"{role_path}/scan/view_{int(view):02d}"


def scan_camera(role_path: str, view: int) -> str:
    """The pinhole under a view's camera pose: only things in that camera's frame go below."""
    return f"{scan_view(role_path, view)}/camera"


def scan_depth(role_path: str, view: int) -> str:
    return f"{scan_camera(role_path, view)}/depth"


def scan_cloud(role_path: str) -> str:
    return f"{role_path}/scan/cloud"


def robot(role_path: str, view: int) -> str:
    """The arm's stick figure at a view, in the base frame (so not under the camera)."""
    return f"{role_path}/scan/arm/view_{int(view):02d}"


def match_root(method: str, deformation: int, trial: int = 0) -> str:
    return f"match/{method}/d{int(deformation)}/t{int(trial)}"


def match_source(method: str, deformation: int, trial: int = 0) -> str:
    return f"{match_root(method, deformation, trial)}/source"


def match_target_colored(method: str, deformation: int, trial: int = 0) -> str:
    return f"{match_root(method, deformation, trial)}/target_colored_by_source"


def match_error(method: str, deformation: int, trial: int = 0) -> str:
    return f"{match_root(method, deformation, trial)}/error"


def results(stage: str) -> str:
    return f"results/{stage}"
