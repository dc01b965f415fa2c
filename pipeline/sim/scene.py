"""A PyBullet scene: table, iiwa + PG 70 + wrist camera, optionally an object.

One DIRECT client per scene, owned by the context manager, so scenes coexist in one
process (each call passes its client id; there is no module-level client):

    with Scene(instance, base_from_object=placement(seed)) as scene:
        sol = solve_ik(scene, base_from_camera, frame="camera")
"""

from __future__ import annotations

import logging

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.sim import quiet_pybullet
from pipeline.sim import constants as C
from pipeline.sim import robot as R
from pipeline.sim.body import ConvexParts, ObjectBody, create_object_body, placement
from pipeline.types import Mesh, ObjectInstance

log = logging.getLogger(__name__)

VERSION = 1


def as_mesh(obj) -> Mesh:
    """The Mesh of an ObjectInstance, or the Mesh itself."""
    if isinstance(obj, ObjectInstance):
        return obj.mesh
    if isinstance(obj, Mesh):
        return obj
    raise InvalidInputError(f"expected an ObjectInstance or a Mesh, got {type(obj).__name__}")


class Scene:
    """The robot cell in its own PyBullet DIRECT client.

    Parameters
    ----------
    obj              : ObjectInstance, Mesh or None (an empty table)
    base_from_object : (4, 4) where to put the object; default `placement(seed)`
    seed             : trial seed for the default placement (None/0 = nominal)
    convex_parts     : ConvexParts of the object mesh for its collision shape (None:
                       its convex hull, fine for scanning, not for grasping)
    density          : kg/m^3; default the object's own `density` attribute if it has
                       one, else OBJECT_DENSITY
    gravity          : whether to switch gravity on (scans do not step the simulation)

    Attributes: client, robot (RobotHandles), table (body id), object (ObjectBody or
    None), base_from_object ((4, 4) as placed, or None).
    """

    def __init__(self, obj=None, *, base_from_object=None, seed=None,
                 convex_parts: ConvexParts | None = None, density: float | None = None,
                 gravity: bool = True):
        self._obj = obj
        self._mesh = None if obj is None else as_mesh(obj)
        if base_from_object is None:
            base_from_object = placement(seed)
        base_from_object = np.asarray(base_from_object, dtype=np.float64)
        if base_from_object.shape != (4, 4) or not np.isfinite(base_from_object).all():
            raise InvalidInputError("base_from_object must be a finite (4, 4) transform")
        self._base_from_object = base_from_object
        self._parts = convex_parts
        self._density = density if density is not None else getattr(obj, "density", C.OBJECT_DENSITY)
        self._gravity = gravity
        self.client = None
        self.robot = None
        self.table = None
        self.object: ObjectBody | None = None

    @property
    def base_from_object(self):
        return None if self._mesh is None else self._base_from_object.copy()

    def __enter__(self) -> "Scene":
        pb = quiet_pybullet()  # the first import of pybullet, its banner hidden
        self.client = pb.connect(pb.DIRECT)
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.client is not None:
            import pybullet as pb

            try:
                pb.disconnect(physicsClientId=self.client)
            except pb.error:  # already gone
                pass
            self.client = None

    def _build(self) -> None:
        import pybullet as pb

        c = self.client
        pb.setPhysicsEngineParameter(
            fixedTimeStep=1.0 / C.PHYSICS_HZ,
            numSolverIterations=C.SOLVER_ITERATIONS,
            physicsClientId=c,
        )
        pb.setGravity(0.0, 0.0, C.GRAVITY if self._gravity else 0.0, physicsClientId=c)
        self.table = add_table(c)
        self.robot = R.load_robot(c)
        # the base is bolted to the table top: no contact between them
        pb.setCollisionFilterPair(self.robot.body, self.table, -1, -1, 0, physicsClientId=c)
        for j in self.robot.finger_joints:
            pb.changeDynamics(
                self.robot.body, j,
                lateralFriction=C.LATERAL_FRICTION,
                spinningFriction=C.SPINNING_FRICTION,
                frictionAnchor=1,
                physicsClientId=c,
            )
        if self._mesh is not None:
            self.object = create_object_body(
                c, self._mesh, self._base_from_object, parts=self._parts, density=self._density
            )


def add_table(client: int) -> int:
    """The table (constants.TABLE_*: a box whose top face is z = TABLE_TOP_Z, lateral
    friction per the protocol) in `client`; returns its body id."""
    import pybullet as pb

    half = C.TABLE_HALF_EXTENTS
    centre = [C.TABLE_CENTER_XY[0], C.TABLE_CENTER_XY[1], C.TABLE_TOP_Z - half[2]]
    table = pb.createMultiBody(
        baseMass=0.0,
        baseCollisionShapeIndex=pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=client),
        baseVisualShapeIndex=pb.createVisualShape(
            pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.6, 0.6, 0.6, 1.0], physicsClientId=client),
        basePosition=centre,
        physicsClientId=client,
    )
    pb.changeDynamics(table, -1, lateralFriction=C.LATERAL_FRICTION, physicsClientId=client)
    return table
