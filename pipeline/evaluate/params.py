"""The evaluate stage's choices (the protocol itself is frozen in `protocol`)."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.evaluate.outcome import ROBOTS
from pipeline.params import Params, param

VERSION = 1


@dataclass(frozen=True)
class EvaluateParams(Params):
    """robot: "arm" (the iiwa driven through IK, the paper's setting) or "floating" (the
    gripper alone on a constraint, grasp quality without the arm); record_hz: trajectory
    samples kept per simulated second (for the recording); density: the object's, which
    a job takes from the dataset (`ObjectInfo.density`)."""

    robot: str = param("arm", choices=ROBOTS, help="arm (the iiwa through IK, the paper's) or floating (the gripper alone)")
    record_hz: float = param(30.0, lo=1.0, hi=240.0, help="trajectory samples kept per simulated second")
    density: float | None = param(None, lo=1.0, hi=30_000.0,
                                  help="kg/m^3 of the true object's body (None: the protocol's 300)")
