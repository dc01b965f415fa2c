"""What the transfer stage returns: the chosen grasp and a record of every grasp it tried.

Both are plain frozen values with read-only arrays. `to_dict()` is JSON-safe (NaN is
written as null) and `from_dict` reads it back; `to_arrays()` gives the same numbers as
arrays for an .npz (per-record arrays stacked, NaN where a record has none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

VERSION = 1

# Why a grasp was rejected (GraspRecord.reason), in the order the checks run.
UNREACHABLE = "unreachable"                  # beyond the arm's reach, or IK misses pre-grasp or grasp
JOINT_LIMITS = "joint_limits"                # an IK answer outside the joint limits
APPROACH_SWINGS_ARM = "approach_swings_arm"  # pre-grasp and grasp postures too far apart for a straight approach
ARM_COLLISION = "arm_collision"              # an arm link near the table or the target's hull
TABLE_COLLISION = "table_collision"          # the gripper too close to the table, at the grasp or on the approach
GRIPPER_COLLISION = "gripper_collision"      # the open gripper inside the target, at the grasp or on the approach
CANNOT_CLOSE = "cannot_close"                # a finger closes on nothing
FINGERTIP_CONTACT = "fingertip_contact"      # a pad touches within pad_margin of its fingertip
REASONS = (UNREACHABLE, JOINT_LIMITS, APPROACH_SWINGS_ARM, ARM_COLLISION, TABLE_COLLISION, GRIPPER_COLLISION,
           CANNOT_CLOSE, FINGERTIP_CONTACT)

# field name -> array shape (None: a scalar or a string)
_RECORD_ARRAYS = {
    "mesh_2_from_tcp_kabsch": (4, 4), "mesh_2_from_tcp_replanned": (4, 4), "delta": (6,),
    "p_X": (2, 3), "p_Y": (2, 3), "p_c_before": (2, 3), "p_c_after": (2, 3),
    "residual_before": (2,), "residual_after": (2,),
    "ik_errors_kabsch": (4,), "ik_errors": (4,),
}
_RESULT_ARRAYS = {
    "mesh_2_from_mesh_1": (4, 4), "base_from_mesh_2": (4, 4), "mesh_2_from_tcp": (4, 4),
    "base_from_tcp": (4, 4), "joints_pregrasp": (7,), "joints_grasp": (7,), "contacts": (2, 3),
}


def rejection_counts(records) -> dict[str, int]:
    """{reason: how many of the GraspRecords it rejected}, in the order first met."""
    out: dict[str, int] = {}
    for r in records:
        if r.reason is not None:
            out[r.reason] = out.get(r.reason, 0) + 1
    return out


def _frozen_or_none(value, shape):
    if value is None:
        return None
    a = np.array(value, dtype=np.float64)  # a copy: the caller's array stays its own
    if a.shape != shape:
        raise ValueError(f"expected shape {shape}, got {a.shape}")
    a.setflags(write=False)
    return a


def _json_value(value):
    if isinstance(value, np.ndarray):
        return [_json_value(v) for v in value.tolist()] if value.ndim else _json_value(value.item())
    if isinstance(value, (list, tuple)):
        return [_json_value(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return None if not math.isfinite(value) else float(value)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    return value


def _float(value) -> float:
    return math.nan if value is None else float(value)


def _array_from_json(value):
    if value is None:
        return None
    return np.array(value, dtype=object).astype(np.float64)  # null -> NaN


@dataclass(frozen=True, eq=False)
class GraspRecord:
    """One ranked grasp as the transfer tried it (mesh_2 frame; rows finger a, finger b).

    rank                      : index into the source GraspSet
    reason                    : None (feasible) or one of REASONS
    detail                    : what failed, in words ("" when feasible)
    opening                   : m, the pad-to-pad distance the fingers close from
    contact_vertices_1        : (2,) the source vertices c_j behind p_Y (params.source_contacts)
    p_X                       : (2, 3) where the pads touch the source at g_i, mesh_1 frame
                                (NaN with params.source_contacts = "planner")
    mesh_2_from_tcp_kabsch    : (4, 4) g_Y = T_21 g_i
    mesh_2_from_tcp_replanned : (4, 4) g'_Y after eq. 3 (None when rejected before it)
    delta                     : (6,) the change g_Y -> g'_Y: translation (m), rotation vector
                                (rad), in g_Y's tcp frame
    p_Y                       : (2, 3) the corresponded finger contacts (V_2[p2p_12[c_j]], see
                                `pipeline.transfer.corresponded_contacts`)
    p_c_before, p_c_after     : (2, 3) where the fingers touch at g_Y and g'_Y (NaN: no touch)
    residual_before/after     : (2,) ‖p_c − p_Y‖ per finger (m)
    cost_before, cost_after   : eq. 3 at g_Y and g'_Y
    ik_errors_kabsch          : (4,) IK [pre-grasp m, rad, grasp m, rad] at g_Y
    ik_errors                 : (4,) the same at the pose finally checked (g'_Y or a back-off)
    n_evaluations             : eq. 3 evaluations spent
    """

    rank: int
    reason: str | None
    detail: str
    opening: float
    contact_vertices_1: tuple
    p_X: np.ndarray
    mesh_2_from_tcp_kabsch: np.ndarray
    p_Y: np.ndarray
    p_c_before: np.ndarray
    residual_before: np.ndarray
    cost_before: float
    ik_errors_kabsch: np.ndarray
    mesh_2_from_tcp_replanned: np.ndarray | None = None
    delta: np.ndarray | None = None
    p_c_after: np.ndarray | None = None
    residual_after: np.ndarray | None = None
    cost_after: float | None = None
    ik_errors: np.ndarray | None = None
    n_evaluations: int = 0

    def __post_init__(self):
        for name, shape in _RECORD_ARRAYS.items():
            object.__setattr__(self, name, _frozen_or_none(getattr(self, name), shape))
        object.__setattr__(self, "contact_vertices_1", tuple(int(v) for v in self.contact_vertices_1))

    def to_dict(self) -> dict:
        return {f.name: _json_value(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> "GraspRecord":
        """The record `to_dict` wrote (null numbers read back as NaN)."""
        values = {k: (_array_from_json(v) if k in _RECORD_ARRAYS else v) for k, v in d.items()}
        values["opening"] = _float(values["opening"])
        values["cost_before"] = _float(values["cost_before"])
        if values.get("cost_after") is not None:
            values["cost_after"] = float(values["cost_after"])
        return cls(**values)


@dataclass(frozen=True, eq=False)
class TransferResult:
    """The transfer of one ranked grasp list onto one target.

    chosen             : index into the source GraspSet of the grasp taken, None if none was feasible
    reason             : why none was (None when one was chosen)
    n_grasps           : how many grasps the source list had
    mesh_2_from_mesh_1 : (4, 4) the Kabsch motion of the region (eq. 2), T_21
    region_rms         : m, the region pairs' residual after it
    base_from_mesh_2   : (4, 4) where the target lies in the robot base frame
    records            : one GraspRecord per grasp tried, in rank order
    For the chosen grasp (None otherwise):
    mesh_2_from_tcp, base_from_tcp : (4, 4) the grasp to execute
    joints_pregrasp, joints_grasp  : (7,) rad, the IK postures
    contacts                       : (2, 3) where the fingers touch, mesh_2 frame
    opening                        : m, the pad-to-pad distance to open to before closing
    params             : the TransferParams as a dict;  version : the stage VERSION
    """

    chosen: int | None
    reason: str | None
    n_grasps: int
    mesh_2_from_mesh_1: np.ndarray
    region_rms: float
    base_from_mesh_2: np.ndarray
    records: tuple
    params: dict
    version: int
    mesh_2_from_tcp: np.ndarray | None = None
    base_from_tcp: np.ndarray | None = None
    joints_pregrasp: np.ndarray | None = None
    joints_grasp: np.ndarray | None = None
    contacts: np.ndarray | None = None
    opening: float | None = None

    def __post_init__(self):
        for name, shape in _RESULT_ARRAYS.items():
            object.__setattr__(self, name, _frozen_or_none(getattr(self, name), shape))
        object.__setattr__(self, "records", tuple(self.records))

    @property
    def feasible(self) -> bool:
        return self.chosen is not None

    @property
    def chosen_record(self) -> GraspRecord | None:
        return None if self.chosen is None else self.records[-1]

    def rejections(self) -> dict[str, int]:
        """{reason: how many grasps it rejected}."""
        return rejection_counts(self.records)

    def to_dict(self) -> dict:
        d = {f.name: _json_value(getattr(self, f.name)) for f in fields(self) if f.name != "records"}
        d["records"] = [r.to_dict() for r in self.records]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "TransferResult":
        values = {k: (_array_from_json(v) if k in _RESULT_ARRAYS else v) for k, v in d.items()}
        values["records"] = tuple(GraspRecord.from_dict(r) for r in d["records"])
        values["region_rms"] = _float(values["region_rms"])
        return cls(**values)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Arrays for an .npz: the result's own (absent ones left out) and the records'
        stacked as `records/<name>` ((R, ...) float64, NaN where a record has none)."""
        out = {name: getattr(self, name) for name in _RESULT_ARRAYS if getattr(self, name) is not None}
        for name, shape in _RECORD_ARRAYS.items():
            rows = [getattr(r, name) for r in self.records]
            out[f"records/{name}"] = np.array(
                [np.full(shape, np.nan) if a is None else a for a in rows], dtype=np.float64
            ).reshape((len(rows), *shape))
        out["records/rank"] = np.array([r.rank for r in self.records], dtype=np.int64)
        out["records/contact_vertices_1"] = np.array([r.contact_vertices_1 for r in self.records],
                                                     dtype=np.int64).reshape(-1, 2)
        out["records/cost"] = np.array(
            [[r.cost_before, math.nan if r.cost_after is None else r.cost_after] for r in self.records],
            dtype=np.float64).reshape(-1, 2)
        return out
