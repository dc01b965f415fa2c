"""Reference kernels: what this machine does in a fixed amount of the project's kinds of
work, so that benchmark figures taken on different machines (or hours) can be read
against each other (`fmgrasp bench machine`).

Each kernel is a small, fixed, deterministic workload shaped like one of the job's costs:

- "basis": the Laplace–Beltrami basis (k = 100) of a 3000-vertex torus, 5 times — the
  match stage's eigen-solve;
- "bullet": 3000 physics steps at the protocol's 240 Hz and 150 solver iterations of a
  stack of boxes resting on a plane (contacts like a grasp's) — the evaluate stage;
- "poisson": Open3D's screened Poisson reconstruction (depth 8, one thread) of 40,000
  oriented points on the torus — the mesh stage;
- "numpy": single-threaded 400 x 400 matrix products — vectorized numerical code;
- "python": a pure-Python loop — interpreter-bound code.

`run_kernel(name)` returns its wall seconds. Run in one process and in several at once,
the ratio of throughputs is the machine's own ceiling for scaling that kind of work
across processes.
"""

from __future__ import annotations

import time

import numpy as np

from pipeline.errors import UnknownNameError

KERNELS = ("basis", "bullet", "poisson", "numpy", "python")

#: the torus of the "basis" kernel: rings x segments vertices, radii (m)
TORUS_RINGS, TORUS_SEGMENTS = 60, 50
TORUS_RADII = (0.1, 0.03)
#: the box stack of the "bullet" kernel
N_BOXES = 6
BOX_HALF = 0.02  # m, cube half-extent
BULLET_STEPS = 3000
#: bases per "basis" kernel run (one takes ~0.3-0.5 s: too short to time two processes)
BASIS_ROUNDS = 5


def torus(rings: int = TORUS_RINGS, segments: int = TORUS_SEGMENTS, radii=TORUS_RADII) -> tuple[np.ndarray, np.ndarray]:
    """A closed torus (trimesh's): vertices (rings * segments, 3) float64, faces
    (2 * rings * segments, 3) int64, wound outward."""
    import trimesh

    tm = trimesh.creation.torus(*radii, major_sections=rings, minor_sections=segments)
    return np.asarray(tm.vertices, dtype=np.float64), np.asarray(tm.faces, dtype=np.int64)


def box_stack(steps: int = BULLET_STEPS) -> np.ndarray:
    """Step the box stack `steps` times in a private DIRECT client; returns the boxes'
    final heights (N_BOXES,) m above the plane (resting: 2 * BOX_HALF * (i + 1/2))."""
    import pybullet as pb

    from pipeline.sim import constants as C

    client = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -9.81, physicsClientId=client)
        pb.setPhysicsEngineParameter(fixedTimeStep=1.0 / C.PHYSICS_HZ, numSolverIterations=C.SOLVER_ITERATIONS,
                                     physicsClientId=client)
        plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=client)
        pb.createMultiBody(0, plane, physicsClientId=client)
        cube = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[BOX_HALF] * 3, physicsClientId=client)
        bodies = []
        for i in range(N_BOXES):
            # a small yaw per box, so that contacts are not all axis-aligned
            quat = pb.getQuaternionFromEuler([0, 0, 0.1 * i])
            bodies.append(pb.createMultiBody(0.1, cube, basePosition=[0, 0, BOX_HALF * (2 * i + 1) + 0.001 * i],
                                             baseOrientation=quat, physicsClientId=client))
        for _ in range(steps):
            pb.stepSimulation(physicsClientId=client)
        return np.array([pb.getBasePositionAndOrientation(b, physicsClientId=client)[0][2] for b in bodies])
    finally:
        pb.disconnect(client)


def _basis() -> None:
    from pipeline.match import compute_basis

    V, F = torus()
    for _ in range(BASIS_ROUNDS):
        compute_basis(V, F, k=100)


def torus_cloud(n: int = 40_000, radii=TORUS_RADII, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """n points (n, 3) on the torus, uniform in its two angles, with outward unit normals (n, 3)."""
    R, r = radii
    u, v = np.random.default_rng(seed).uniform(0, 2 * np.pi, (2, n))
    normals = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], -1)
    centre = np.stack([R * np.cos(u), R * np.sin(u), np.zeros(n)], -1)
    return centre + r * normals, normals


def _poisson() -> None:
    import open3d as o3d

    points, normals = torus_cloud()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.normals = o3d.utility.Vector3dVector(normals)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=8, n_threads=1)


def _numpy() -> None:
    a = np.random.default_rng(0).random((400, 400))
    for _ in range(200):
        a = a @ a
        a /= np.abs(a).max()


def _python() -> None:
    s = 0
    for i in range(10_000_000):
        s += i * i % 7


def blas() -> list[str]:
    """The BLAS libraries loaded in this process (numpy's and scipy's), one line each:
    "openblas 0.3.30 Haswell, 1 thread". The kernel architecture is the machine's or its
    environment's (OPENBLAS_CORETYPE pins it): on one AMD EPYC machine the pinned Haswell
    kernels ran fm+bcicp at 0.68 s a pair where OpenBLAS's own pick, SkylakeX, ran it at
    0.53-0.55 s (README, "Measured results"), so figures are compared only beside it."""
    import scipy.linalg  # noqa: F401  (loads scipy's own OpenBLAS, if it has one)
    from threadpoolctl import threadpool_info

    lines = []
    for lib in threadpool_info():
        if lib.get("user_api") != "blas":
            continue
        n = lib.get("num_threads")
        parts = [lib.get("internal_api", "?"), lib.get("version") or "", lib.get("architecture") or ""]
        lines.append(" ".join(x for x in parts if x) + f", {n} thread{'s' if n != 1 else ''}")
    return sorted(set(lines))


def run_kernel(name: str) -> float:
    """Wall seconds of kernel `name` (one of KERNELS), in this process."""
    fn = {"basis": _basis, "bullet": box_stack, "poisson": _poisson, "numpy": _numpy, "python": _python}.get(name)
    if fn is None:
        raise UnknownNameError("kernel", name, KERNELS)
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0
