"""Parallel-jaw grasps and the gripper's geometry, shared by plan, transfer and evaluate.

Frames (docs/architecture.md, "Frames"):

- **tcp**: the tool centre point of the PG 70-like gripper, midway between the finger
  pads at their mid-height. z = approach direction (from the palm towards the fingertips),
  x = closing direction: finger a's pad faces -x from the +x side, finger b's faces +x
  from the -x side. y = along the pad width.
- A grasp is a pose `mesh_from_tcp` in the frame of the mesh it was planned on (the robot
  base frame for scanned meshes, the object frame for ground-truth meshes); the job knows
  `base_from_mesh`.

The gripper model holds every size the planner, the collision checks and the transfer's
finger-closing model use, derived from `pipeline.sim.constants` (which also builds the
simulated gripper), so there is one source for each number.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.sim import constants as C

VERSION = 1


@dataclass(frozen=True)
class Box:
    """An oriented box in the tcp frame: centre (3,), half extents (3,), axes = tcp axes."""

    centre: tuple[float, float, float]
    half: tuple[float, float, float]


@dataclass(frozen=True)
class GripperModel:
    """The PG 70-like gripper as the planner sees it (metres, radians).

    stroke            : largest pad-to-pad opening
    pad_width         : pad size along tcp y
    finger_length     : pad size along tcp z (the pad spans z in [-L/2, L/2])
    finger_thickness  : finger size along tcp x
    jaw_height, jaw_width, jaw_depth : the slide under the body (z, y, x sizes)
    palm_size         : (x, y, z) of the gripper body
    palm_gap          : distance from the pads' centre (tcp) up to the jaw guide face
    tcp_from_flange_z : tcp to flange along -z
    friction          : Coulomb coefficient of the pads (the cone's half angle is atan)
    contact_radius    : LoCoMo's finger radius: the neighbourhood a contact is judged on
    pregrasp_distance : how far back along -z the pre-grasp pose stands
    lift_height       : how far up the post-grasp pose lifts (base z)
    """

    stroke: float = C.GRIPPER_STROKE
    pad_width: float = C.GRIPPER_PAD_WIDTH
    finger_length: float = C.GRIPPER_FINGER_LENGTH
    finger_thickness: float = C.GRIPPER_FINGER_THICKNESS
    jaw_height: float = C.GRIPPER_JAW_HEIGHT
    jaw_width: float = 0.030
    jaw_depth: float = 0.020
    palm_size: tuple[float, float, float] = (0.090, 0.065, C.GRIPPER_BODY_HEIGHT)
    tcp_from_flange_z: float = C.FLANGE_FROM_TCP_Z
    friction: float = C.LATERAL_FRICTION
    contact_radius: float = C.GRIPPER_PAD_WIDTH / 2
    pregrasp_distance: float = 0.10
    lift_height: float = 0.20
    extra: dict = field(default_factory=dict, compare=False)

    @property
    def palm_gap(self) -> float:
        return self.finger_length / 2 + self.jaw_height

    @property
    def friction_half_angle(self) -> float:
        return float(np.arctan(self.friction))

    def boxes(self, opening: float) -> dict[str, Box]:
        """The gripper's collision boxes in the tcp frame with the pads `opening` apart.

        Keys: "palm", "jaw_a", "jaw_b", "finger_a", "finger_b" (a on +x, b on -x).
        """
        if not 0.0 <= opening <= self.stroke + 1e-9:
            raise InvalidInputError(f"opening must be in [0, {self.stroke}] m, got {opening}")
        q = opening / 2
        L, t = self.finger_length, self.finger_thickness
        px, py, pz = self.palm_size
        z_jaw = -L / 2 - self.jaw_height / 2
        z_palm = -L / 2 - self.jaw_height - pz / 2
        out = {"palm": Box((0.0, 0.0, z_palm), (px / 2, py / 2, pz / 2))}
        for name, s in (("a", 1.0), ("b", -1.0)):
            out[f"finger_{name}"] = Box((s * (q + t / 2), 0.0, 0.0), (t / 2, self.pad_width / 2, L / 2))
            out[f"jaw_{name}"] = Box((s * (q + self.jaw_depth / 2), 0.0, z_jaw),
                                     (self.jaw_depth / 2, self.jaw_width / 2, self.jaw_height / 2))
        return out


GRIPPER = GripperModel()

#: How close IK must bring the tcp to a grasp (and its pre-grasp) for the arm to take it:
#: the transfer stage's reach check and the evaluate stage's check of the joints it is
#: given use the same numbers.
GRASP_IK_POSITION_TOLERANCE = 0.005  # m
GRASP_IK_ROTATION_TOLERANCE_DEG = 3.0

#: How far from a fingertip a contact must lie, for the planner's grasps and the
#: transfer's re-planned ones alike: a pinch on the pads' last millimetre holds only a rim.
#: Without it in the transfer, eq. 3 lifted a Table I pliers grasp until the fingertips
#: alone held the handle's edge (0.2 mm; it dropped). More is worse on the low parts:
#: with the fingertips kept 2 mm above the table, a contact 4 mm from them must sit 6 mm
#: up — 4 mm for both left the cable plug one grasp, 4 mm in the transfer alone refused
#: many cable grasps (measured, docs/architecture.md "Plan, transfer").
PAD_MARGIN = 0.002  # m


@dataclass(frozen=True, eq=False)
class GraspSet:
    """Ranked parallel-jaw grasps on one mesh, best first, in that mesh's frame.

    mesh_from_tcp    : (G, 4, 4) float64, the grasp pose
    contacts         : (G, 2, 3) float64, where finger a (+x) and finger b (-x) touch
    contact_normals  : (G, 2, 3) float64, outward surface normals there
    contact_vertices : (G, 2) int64, nearest mesh vertex to each contact (the c_j of eq. 3)
    width            : (G,) float64, distance between the two contacts
    score            : (G,) float64, the planner's probability (higher is better)
    """

    mesh_from_tcp: np.ndarray
    contacts: np.ndarray
    contact_normals: np.ndarray
    contact_vertices: np.ndarray
    width: np.ndarray
    score: np.ndarray

    def __post_init__(self):
        g = len(self.score)
        shapes = {"mesh_from_tcp": (g, 4, 4), "contacts": (g, 2, 3), "contact_normals": (g, 2, 3),
                  "contact_vertices": (g, 2), "width": (g,), "score": (g,)}
        for name, shape in shapes.items():
            a = np.ascontiguousarray(getattr(self, name),
                                     dtype=np.int64 if name == "contact_vertices" else np.float64)
            if a.shape != shape:
                raise InvalidInputError(f"GraspSet.{name} must have shape {shape}, got {a.shape}")
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    def __len__(self) -> int:
        return len(self.score)

    def take(self, index) -> "GraspSet":
        """A GraspSet of the grasps at `index` (an int array, a slice or a bool mask)."""
        return GraspSet(**{name: getattr(self, name)[index] for name in ARRAY_NAMES})

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in ARRAY_NAMES}

    @classmethod
    def from_arrays(cls, arrays) -> "GraspSet":
        return cls(**{name: np.asarray(arrays[name]) for name in ARRAY_NAMES})

    @classmethod
    def empty(cls) -> "GraspSet":
        return cls(np.zeros((0, 4, 4)), np.zeros((0, 2, 3)), np.zeros((0, 2, 3)),
                   np.zeros((0, 2), np.int64), np.zeros(0), np.zeros(0))


ARRAY_NAMES = ("mesh_from_tcp", "contacts", "contact_normals", "contact_vertices", "width", "score")


def pregrasp_pose(frame_from_tcp: np.ndarray, distance: float = GRIPPER.pregrasp_distance) -> np.ndarray:
    """(…, 4, 4): the grasp pose moved back by `distance` along its own -z (approach)."""
    T = np.array(frame_from_tcp, dtype=np.float64, copy=True)
    T[..., :3, 3] -= distance * T[..., :3, 2]
    return T


def postgrasp_pose(base_from_tcp: np.ndarray, height: float = GRIPPER.lift_height) -> np.ndarray:
    """(…, 4, 4): the grasp pose lifted by `height` along the base frame's +z."""
    T = np.array(base_from_tcp, dtype=np.float64, copy=True)
    T[..., 2, 3] += height
    return T
