"""The result of one grasp trial: verdicts, contacts, slip, and a trajectory to replay.

`TrialOutcome.to_dict()` is JSON-safe (no arrays, no NaN); `arrays()` holds the
contacts and the sampled trajectory for an .npz; `from_parts(dict, arrays)` puts them
back together. `wall_seconds` is the one field that differs between two runs of the same
trial (`same_result` ignores it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.evaluate import protocol as P

VERSION = 2

ROBOTS = ("arm", "floating")


@dataclass(frozen=True, eq=False)
class Trajectory:
    """The trial sampled at its record rate, for recordings.

    times           : (T,) float64, simulated seconds since the trial started
    base_from_object: (T, 4, 4) float64, the object as it moved
    base_from_tcp   : (T, 4, 4) float64, the tcp as it moved (not as commanded)
    opening         : (T,) float64, pad-to-pad distance (m)
    phase           : (T,) int16, index into `phase_names`
    arm_joints      : (T, 7) float64 in arm mode, (T, 0) floating
    phase_names     : the phase names `phase` indexes
    """

    times: np.ndarray
    base_from_object: np.ndarray
    base_from_tcp: np.ndarray
    opening: np.ndarray
    phase: np.ndarray
    arm_joints: np.ndarray
    phase_names: tuple[str, ...]

    def __post_init__(self):
        n = len(self.times)
        shapes = {"times": (n,), "base_from_object": (n, 4, 4), "base_from_tcp": (n, 4, 4),
                  "opening": (n,), "phase": (n,)}
        for name, shape in shapes.items():
            a = np.ascontiguousarray(getattr(self, name), dtype=np.int16 if name == "phase" else np.float64)
            if a.shape != shape:
                raise InvalidInputError(f"Trajectory.{name} must have shape {shape}, got {a.shape}")
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        joints = np.ascontiguousarray(self.arm_joints, dtype=np.float64)
        if joints.ndim != 2 or len(joints) != n or joints.shape[1] not in (0, 7):
            raise InvalidInputError(f"Trajectory.arm_joints must have shape ({n}, 7) or ({n}, 0), "
                                    f"got {joints.shape}")
        joints.setflags(write=False)
        object.__setattr__(self, "arm_joints", joints)
        object.__setattr__(self, "phase_names", tuple(self.phase_names))

    @property
    def phases(self) -> list[str]:
        """The phase name of every sample."""
        return [self.phase_names[i] for i in self.phase]

    @classmethod
    def empty(cls) -> "Trajectory":
        return cls(np.zeros(0), np.zeros((0, 4, 4)), np.zeros((0, 4, 4)), np.zeros(0),
                   np.zeros(0, np.int16), np.zeros((0, 0)), ())


@dataclass(frozen=True, eq=False)
class TrialOutcome:
    """One grasp trial (DESIGN §1: the evaluate stage's output).

    robot         : "arm" or "floating"
    lift, rotate, shake : whether the object was still held after each test
    part          : both finger contacts inside the footprint; None when not judged
    failure       : None, or why the trial stopped: "unreachable", "missed" (the fingers
                    closed on nothing), "dropped during lift" / "... rotate" / "... shake",
                    "shake out of reach" (arm: no horizontal line of SHAKE_MIN_STROKE from
                    the lifted grasp), or a caller's reason (`failed_trial`)
    contacts_object : (2, 3) float64, finger a's and b's contact on the object after
                    closing, object frame; NaN rows where a finger touched nothing
    contact_template_vertices : (2,) int64, nearest vertex of the true mesh (= template
                    vertex) to each contact; -1 where none
    grip_width    : m, pad-to-pad after closing (NaN if the trial never closed)
    slip          : {test: {"mm": .., "deg": ..}} object motion in the hand from the end
                    of closing to the end of each test that ran
    tracking      : {phase: {"mm": .., "deg": ..}} the largest error between the commanded
                    and the actual tcp pose in each phase that ran
    table_contact_steps : {phase: steps} physics steps in which the robot (arm links,
                    gripper) touched the table
    shake_motion  : the shake the trial ran ({} if it never got there): "mode", and as
                    commanded "amplitude_m", "cycles", "omega_rad_s", "time_scale" (w' / w:
                    1 at the protocol's, < 1 where the arm cannot shake that fast),
                    "peak_speed_m_s", "peak_acceleration_m_s2", "limited_by" ("protocol" or
                    the arm's bounding joint), "direction" (base frame), "present_yaw_deg",
                    "sign" (direction = sign x the presented rotation axis);
                    the arm's also its "speed_bound_rad_s", "torque_bound_rad_s" and
                    "yaw_from_default_deg" (`arm_shake`); and as achieved, from the tcp's
                    positions at every physics step, "achieved_peak_speed_m_s" and
                    "achieved_peak_acceleration_m_s2"
    sim_seconds, wall_seconds : simulated and wall-clock duration
    protocol      : every protocol and physics constant (`protocol.protocol_dict()`)
    trajectory    : the sampled motion (`Trajectory`)
    """

    robot: str
    lift: bool
    rotate: bool
    shake: bool
    part: bool | None
    failure: str | None
    contacts_object: np.ndarray
    contact_template_vertices: np.ndarray
    grip_width: float
    slip: dict
    tracking: dict
    table_contact_steps: dict
    sim_seconds: float
    wall_seconds: float
    shake_motion: dict = field(default_factory=dict)
    protocol: dict = field(default_factory=P.protocol_dict)
    trajectory: Trajectory = field(default_factory=Trajectory.empty)

    def __post_init__(self):
        if self.robot not in ROBOTS:
            raise InvalidInputError(f"robot must be one of {ROBOTS}, got {self.robot!r}")
        c = np.ascontiguousarray(self.contacts_object, dtype=np.float64)
        v = np.ascontiguousarray(self.contact_template_vertices, dtype=np.int64)
        if c.shape != (2, 3) or v.shape != (2,):
            raise InvalidInputError("contacts_object must be (2, 3) and contact_template_vertices (2,)")
        c.setflags(write=False)
        v.setflags(write=False)
        object.__setattr__(self, "contacts_object", c)
        object.__setattr__(self, "contact_template_vertices", v)

    @property
    def tests(self) -> dict[str, bool]:
        return {"lift": self.lift, "rotate": self.rotate, "shake": self.shake}

    def to_dict(self) -> dict:
        """JSON-safe summary: every field except the trajectory; NaN becomes None."""
        return {
            "robot": self.robot,
            "lift": self.lift,
            "rotate": self.rotate,
            "shake": self.shake,
            "part": self.part,
            "failure": self.failure,
            "contacts_object": [[_finite(x) for x in row] for row in self.contacts_object],
            "contact_template_vertices": [int(v) for v in self.contact_template_vertices],
            "grip_width": _finite(self.grip_width),
            "slip": _clean(self.slip),
            "tracking": _clean(self.tracking),
            "table_contact_steps": {k: int(v) for k, v in self.table_contact_steps.items()},
            "shake_motion": _json_safe(self.shake_motion),
            "sim_seconds": float(self.sim_seconds),
            "wall_seconds": float(self.wall_seconds),
            "protocol": dict(self.protocol),
            "phase_names": list(self.trajectory.phase_names),
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays, for an .npz (no object arrays)."""
        t = self.trajectory
        return {
            "contacts_object": self.contacts_object,
            "contact_template_vertices": self.contact_template_vertices,
            "times": t.times,
            "base_from_object": t.base_from_object,
            "base_from_tcp": t.base_from_tcp,
            "opening": t.opening,
            "phase": t.phase,
            "arm_joints": t.arm_joints,
        }

    @classmethod
    def from_parts(cls, summary: dict, arrays) -> "TrialOutcome":
        """Inverse of (`to_dict()`, `arrays()`)."""
        trajectory = Trajectory(
            times=arrays["times"], base_from_object=arrays["base_from_object"],
            base_from_tcp=arrays["base_from_tcp"], opening=arrays["opening"],
            phase=arrays["phase"], arm_joints=arrays["arm_joints"],
            phase_names=tuple(summary.get("phase_names", ())),
        )
        return cls(
            robot=summary["robot"], lift=summary["lift"], rotate=summary["rotate"],
            shake=summary["shake"], part=summary["part"], failure=summary["failure"],
            contacts_object=np.asarray(arrays["contacts_object"]),
            contact_template_vertices=np.asarray(arrays["contact_template_vertices"]),
            grip_width=math.nan if summary["grip_width"] is None else summary["grip_width"],
            slip=summary["slip"], tracking=summary["tracking"],
            table_contact_steps=summary["table_contact_steps"],
            shake_motion=summary.get("shake_motion", {}),
            sim_seconds=summary["sim_seconds"], wall_seconds=summary["wall_seconds"],
            protocol=summary["protocol"], trajectory=trajectory,
        )

    def same_result(self, other: "TrialOutcome") -> bool:
        """Bit-identical results (every number and array), wall-clock time aside."""
        a, b = self.to_dict(), other.to_dict()
        a.pop("wall_seconds")
        b.pop("wall_seconds")
        if a != b:
            return False
        x, y = self.arrays(), other.arrays()
        return all(np.array_equal(x[k], y[k], equal_nan=x[k].dtype.kind == "f") for k in x)


def _finite(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _json_safe(value):
    """A JSON-safe copy of nested dicts/lists of numbers, strings, bools and None; a
    non-finite float becomes None."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (bool, str)) or value is None:
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    return _finite(value)


def _clean(d: dict) -> dict:
    return {k: (_clean(v) if isinstance(v, dict) else _finite(v)) for k, v in d.items()}


def failed_trial(reason: str, robot: str = "arm", judge_part: bool = True) -> TrialOutcome:
    """A trial that never ran (no feasible grasp, say): every test and the part fail,
    with `reason` recorded (DESIGN §1.1: a failed trial is a result, not an error).
    judge_part False: the part is not judged (None), as for a trial with no footprint."""
    if not reason:
        raise InvalidInputError("a failed trial needs a reason")
    return TrialOutcome(
        robot=robot, lift=False, rotate=False, shake=False, part=False if judge_part else None, failure=str(reason),
        contacts_object=np.full((2, 3), np.nan), contact_template_vertices=np.full(2, -1),
        grip_width=math.nan, slip={}, tracking={}, table_contact_steps={},
        sim_seconds=0.0, wall_seconds=0.0,
    )
