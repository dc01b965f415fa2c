"""The simulated robot cell (PyBullet, DIRECT mode, one client per Scene).

- `constants`  : frames, table, robot, gripper, camera, noise, physics (one place)
- `scene`      : `Scene` context manager (table, iiwa + PG 70 + wrist camera, object)
- `robot`      : the merged URDF, FK, `solve_ik` checked by FK, contact queries
- `gripper`    : finger commands with force limits, grip-force measurement
- `camera`     : TinyRenderer depth + segmentation, back-projection
- `body`       : `placement(seed)`, `convex_decomposition` -> `ConvexParts`, object bodies
"""

import os as _os


def _import_pybullet_quietly() -> None:
    """Import pybullet once with stderr closed: its C start-up banner ("pybullet build
    time: ...") would otherwise open every command's progress output."""
    import ctypes
    import sys

    sys.stderr.flush()
    saved, null = _os.dup(2), _os.open(_os.devnull, _os.O_WRONLY)
    try:
        _os.dup2(null, 2)
        import pybullet  # noqa: F401

        ctypes.CDLL(None).fflush(None)
    finally:
        _os.dup2(saved, 2)
        _os.close(saved)
        _os.close(null)


_import_pybullet_quietly()

from pipeline.sim import body, camera, constants, gripper, robot, scene  # noqa: E402
from pipeline.sim.body import ConvexParts, convex_decomposition, object_pose, placement  # noqa: E402
from pipeline.sim.robot import IKSolution  # noqa: E402
from pipeline.sim.scene import Scene  # noqa: E402

#: The robot cell as a whole (scene constants, robot and gripper model, camera, bodies):
#: enters every artifact key, so changing any of them invalidates what they produced.
SIM_VERSION = ".".join(
    f"{m.__name__.rsplit('.', 1)[1]}{m.VERSION}" for m in (constants, scene, robot, gripper, camera, body)
)

__all__ = [
    "SIM_VERSION",
    "ConvexParts",
    "IKSolution",
    "Scene",
    "convex_decomposition",
    "object_pose",
    "placement",
    "solve_ik",
]


def solve_ik(scene: Scene, base_from_target, *, frame: str = "tcp", **kw) -> IKSolution:
    """IK for `frame` ("tcp", "flange"/"ee", "camera") of the scene's robot; see robot.solve_ik."""
    from pipeline.sim.robot import solve_ik as _solve

    return _solve(scene.client, scene.robot, base_from_target, frame=frame, **kw)
