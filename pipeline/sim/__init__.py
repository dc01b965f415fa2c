"""The simulated robot cell (PyBullet, DIRECT mode, one client per Scene).

- `constants`  : frames, table, robot, gripper, camera, noise, physics (one place)
- `scene`      : `Scene` context manager (table, iiwa + PG 70 + wrist camera, object)
- `robot`      : the merged URDF, FK, `solve_ik` checked by FK, contact queries
- `gripper`    : finger commands with force limits, grip-force measurement
- `camera`     : TinyRenderer depth + segmentation, back-projection
- `body`       : `placement(seed)`, `convex_decomposition` -> `ConvexParts`, object bodies

Importing this package, or any of its modules, has no side effects and does not load
PyBullet: `import pipeline.sim.constants` is plain Python. PyBullet is imported where a
client is made (`Scene.__enter__`, through `quiet_pybullet`, which hides its start-up
banner) and, inside the functions that take a client id, by a local `import pybullet`.
Code of its own that needs the module should call `quiet_pybullet()` rather than
`import pybullet` at module level. The names below (`Scene`, `placement`, `SIM_VERSION`,
...) are loaded on first access.
"""

from __future__ import annotations

import importlib
import os
import sys
import threading
from typing import TYPE_CHECKING, Any

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1

_SUBMODULES = ("body", "camera", "constants", "gripper", "robot", "scene")
#: Exported name -> the submodule that defines it.
_EXPORTS = {
    "ConvexParts": "body",
    "convex_decomposition": "body",
    "object_pose": "body",
    "placement": "body",
    "IKSolution": "robot",
    "Scene": "scene",
}

__all__ = [
    "SIM_VERSION",
    "ConvexParts",
    "IKSolution",
    "Scene",
    "convex_decomposition",
    "object_pose",
    "placement",
    "quiet_pybullet",
    "solve_ik",
]

if TYPE_CHECKING:
    from pipeline.sim.body import ConvexParts, convex_decomposition, object_pose, placement  # noqa: F401
    from pipeline.sim.robot import IKSolution
    from pipeline.sim.scene import Scene

_import_lock = threading.Lock()


def quiet_pybullet():
    """The `pybullet` module, imported on the first call with file descriptor 2 pointed
    at /dev/null: its C start-up banner ("pybullet build time: ...") would otherwise
    open every command's progress output. Later calls return the loaded module (as does
    any `import pybullet` after the first call).

    The redirection is process-wide while the import runs, so stderr written by other
    threads in that moment is lost too.
    """
    module = sys.modules.get("pybullet")
    if module is not None:
        return module
    import ctypes

    with _import_lock:
        if "pybullet" not in sys.modules:
            sys.stderr.flush()
            saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(null, 2)
                import pybullet  # noqa: F401

                ctypes.CDLL(None).fflush(None)
            finally:
                os.dup2(saved, 2)
                os.close(saved)
                os.close(null)
    return sys.modules["pybullet"]


def _sim_version() -> str:
    """The robot cell as a whole (scene constants, robot and gripper model, camera,
    bodies): enters every artifact key, so changing any of them invalidates what they
    produced."""
    parts = [importlib.import_module(f"{__name__}.{m}")
             for m in ("constants", "scene", "robot", "gripper", "camera", "body")]
    return ".".join(f"{m.__name__.rsplit('.', 1)[1]}{m.VERSION}" for m in parts)


def __getattr__(name: str) -> Any:
    """Submodules, the exported names and SIM_VERSION, loaded on first access."""
    if name in _SUBMODULES:
        value = importlib.import_module(f"{__name__}.{name}")
    elif name in _EXPORTS:
        value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    elif name == "SIM_VERSION":
        value = _sim_version()
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_SUBMODULES, *_EXPORTS, "SIM_VERSION"})


def solve_ik(scene: Scene, base_from_target, *, frame: str = "tcp", **kw) -> IKSolution:
    """IK for `frame` ("tcp", "flange"/"ee", "camera") of the scene's robot; see robot.solve_ik."""
    from pipeline.sim.robot import solve_ik as _solve

    return _solve(scene.client, scene.robot, base_from_target, frame=frame, **kw)
