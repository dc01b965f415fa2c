"""The grasp-test protocol, frozen (DESIGN §1.1), in one place.

Every number here enters every trial's result (`protocol_dict()`), and changing any of
them bumps `VERSION`. The paper (de Farias et al. 2022, §IV.C, after Bekiroglu et al.
2020) gives: close with 50 N; lift 20 cm at 10 cm/s; rotate from 90° to −90° at 45°/s;
shake sinusoidally with 0.25 m amplitude and 10 m/s² peak acceleration; in that order,
stopping at the first drop. What the paper leaves open is fixed here and documented where
it is decided:

- approach: from the pre-grasp pose (PREGRASP_DISTANCE back along the tcp's −z) to the
  grasp in a straight line at APPROACH_SPEED, fingers fully open;
- close: the force-limited velocity close of `pipeline.sim.gripper.command_grip`, for
  CLOSE_DURATION (long enough for a full 34 mm finger travel plus settling), the tcp held;
- lift: straight up (base +z) at constant speed;
- present: the paper "moves the manipulator to be in 90-90 configuration" before it
  rotates. We read that as presenting the grasp to each test: before the rotate test a
  grasp from above (approach within PRESENT_TILT_DEG of vertical) yaws, about the
  vertical through the grasp centre at PRESENT_SPEED_DEG, until the rotation axis points
  radially from the robot's base (a side grasp rotates by rolling its wrist, wherever it
  is); before the shake test every grasp yaws until that axis is tangential (the
  default; the arm chooses its own, see "shake"). These are the directions in which the
  iiwa can turn (`trajectory.presentation_yaws` says why); both robot modes run the same
  trajectory up to the shake. A presentation belongs to its test;
- rotate: about the horizontal axis through the grasp centre (the tcp origin) that is
  perpendicular to the closing direction, 0 → +90° → −90° → 0 at 45°/s. The return to 0
  belongs to the rotate test, so that the shake starts from the lifted grasp, where
  "horizontal, perpendicular to the closing direction" is defined (at ±90° the closing
  direction of a top-down grasp is vertical);
- shake: along that same horizontal axis, x(t) = A (1 − cos ωt), ω = sqrt(a_peak / A),
  SHAKE_CYCLES full periods (it starts and ends at rest at x = 0), towards the side that
  keeps the far end nearer the robot. That is the floating gripper's shake, exactly. The
  iiwa cannot do it: its peak speed A ω = 1.58 m/s is beyond the arm's joint speeds in
  every direction and posture near the grasps (it reaches 1.0-1.1 m/s at best), and
  tracking it step by step saturated the joints and shook the object with 100-450 m/s²
  instead of 10. So the arm plans its shake (`arm_shake`): the presentation yaw (any
  multiple of SHAKE_YAW_STEP_DEG from the default, refined; the shake stays horizontal
  and perpendicular to the closing direction) and sign where its joints allow the
  highest ω' <= ω, then the protocol's A and cycles at ω' as a joint-space trajectory
  within ARM_SPEED_MARGIN of the joints' speeds and ARM_TORQUE_MARGIN of their torques.
  Never faster than the protocol (peak A ω'² <= 10 m/s²), as fast as the arm can; each
  result records the ω' it ran (`TrialOutcome.shake_motion`);
- after each test the tcp holds still for SETTLE_DURATION, then "held" is judged: both
  fingers touch the object and the table does not (a touch is a contact point closer than
  TOUCH_DISTANCE). During a test, no finger touching the object for DROP_GRACE is a drop
  there and then (it cannot come back), which ends the trial early.

Physics (240 Hz, 150 solver iterations, friction 1.0 / 0.05, friction anchors) is set by
`pipeline.sim`; its values are copied into the protocol record so a result says what
it ran with.
"""

from __future__ import annotations

import math

from pipeline.grasp import GRASP_IK_POSITION_TOLERANCE, GRASP_IK_ROTATION_TOLERANCE_DEG, GRIPPER
from pipeline.sim import constants as C

VERSION = 3

# --- approach and close ------------------------------------------------------------
PREGRASP_DISTANCE = GRIPPER.pregrasp_distance  # m, back along the tcp's -z
APPROACH_SPEED = 0.10  # m/s (the lift's speed; the paper gives none)
GRIP_FORCE = C.GRIPPER_FORCE  # N per finger, force-limited close
GRIP_SPEED = 0.05  # m/s per finger while closing
CLOSE_DURATION = 1.0  # s: 34 mm at 5 cm/s is 0.68 s, the rest lets the force settle

# --- tests -------------------------------------------------------------------------
LIFT_HEIGHT = GRIPPER.lift_height  # m, along base +z
LIFT_SPEED = 0.10  # m/s
ROTATE_ANGLES_DEG = (90.0, -90.0, 0.0)  # waypoints from 0, in order
ROTATE_SPEED_DEG = 45.0  # deg/s
# The presentation yaws (see above): about the vertical through the grasp, which loads
# the grasp little; as fast as the iiwa's wrist turns comfortably (A7: 135 deg/s).
PRESENT_SPEED_DEG = 90.0  # deg/s
# A grasp whose approach is within this of vertical is presented (turned) for the rotate
# test; one closer to horizontal rotates by rolling its wrist where it is.
PRESENT_TILT_DEG = 60.0
# Which way round a presentation turns: the shortest way that keeps the arm's wrist (A7)
# this far inside its range, when the arm's grasp posture is known.
WRIST_MARGIN_DEG = 15.0
SHAKE_AMPLITUDE = 0.25  # m, A in x = A (1 - cos wt): 0 .. 2A, mean A
SHAKE_PEAK_ACCELERATION = 10.0  # m/s^2 = A w^2
SHAKE_CYCLES = 3
SHAKE_OMEGA = math.sqrt(SHAKE_PEAK_ACCELERATION / SHAKE_AMPLITUDE)  # rad/s
SETTLE_DURATION = 0.25  # s, the tcp still before "held" is judged
TESTS = ("lift", "rotate", "shake")

# --- judging -----------------------------------------------------------------------
TOUCH_DISTANCE = 0.001  # m, a contact point this close counts as touching
DROP_GRACE = 0.25  # s without any finger on the object during a test = dropped

# --- arm mode ----------------------------------------------------------------------
# KUKA LBR iiwa 14 R820 data sheet (the pybullet_data model is the iiwa 14; its URDF says
# 10 rad/s and 300 Nm for every joint, which no real iiwa does).
ARM_MAX_JOINT_VELOCITY_DEG = (85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0)  # deg/s
ARM_MAX_JOINT_TORQUE = (320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0)  # Nm
# Joint position control with the IK path's velocity fed forward; this gain keeps the
# tcp within ~0.5 mm of a 10 cm/s line (PyBullet's default 0.1 lags ~4 mm).
ARM_POSITION_GAIN = 0.3
# The pre-grasp and grasp joints must put the tcp this close to the poses asked for.
# joints handed over by the transfer stage are taken when they reach the grasp as closely
# as the transfer's own reach check asked (they did: 0.0 mm and 2.1 deg was refused when
# this was the scan's 2 mm / 1 deg)
ARM_START_TOLERANCE = GRASP_IK_POSITION_TOLERANCE  # m
ARM_START_ROTATION_TOLERANCE_DEG = GRASP_IK_ROTATION_TOLERANCE_DEG

# The arm's shake, planned in joint space (`arm_shake`, which says why): the iiwa cannot
# reach the protocol's 1.58 m/s along the shake's 0.5 m, so it shakes with the protocol's
# amplitude and cycles at the highest w' <= SHAKE_OMEGA its joints allow, recorded.
ARM_SPEED_MARGIN = 0.95  # of each joint's speed limit the plan may use
ARM_TORQUE_MARGIN = 0.8  # of each joint's torque (the held object is not in the model)
ARM_JOINT_MARGIN_DEG = 2.0  # the planned joints keep this far inside their limits
SHAKE_YAW_STEP_DEG = 15.0  # presentation yaws tried: the default one and every step from it,
SHAKE_REFINE_CANDIDATES = 3  # then about the best few,
SHAKE_REFINE_LEVELS = 4  # halving the step this many times (to 0.94 deg)
SHAKE_OMEGA_TIE = 0.01  # within this fraction of the fastest, the nearest to the default
SHAKE_SEARCH_SAMPLES = 10  # joint path samples along a candidate's 2A line (search) ...
SHAKE_PLAN_SAMPLES = 100  # ... and along the chosen one (the executed path)
SHAKE_MIN_STROKE = 0.10  # m: with no direction this long the arm cannot shake (a result)

# --- floating mode -----------------------------------------------------------------
# The fixed constraint that carries the gripper alone: strong enough for the 1.6 kg hand
# plus object at the shake's 10 m/s^2 with margin, so the tcp follows to ~0.1 mm.
FLOATING_MAX_FORCE = 2000.0  # N


def protocol_dict() -> dict:
    """Every protocol and physics constant a trial ran with, JSON-safe (floats, ints, lists)."""
    return {
        "version": VERSION,
        "pregrasp_distance_m": PREGRASP_DISTANCE,
        "approach_speed_m_s": APPROACH_SPEED,
        "grip_force_n": GRIP_FORCE,
        "grip_speed_m_s": GRIP_SPEED,
        "close_duration_s": CLOSE_DURATION,
        "lift_height_m": LIFT_HEIGHT,
        "lift_speed_m_s": LIFT_SPEED,
        "rotate_angles_deg": list(ROTATE_ANGLES_DEG),
        "rotate_speed_deg_s": ROTATE_SPEED_DEG,
        "rotate_axis": "horizontal, through the grasp centre, perpendicular to the closing direction",
        "shake_amplitude_m": SHAKE_AMPLITUDE,
        "shake_peak_acceleration_m_s2": SHAKE_PEAK_ACCELERATION,
        "shake_omega_rad_s": SHAKE_OMEGA,
        "shake_cycles": SHAKE_CYCLES,
        "shake_direction": "horizontal, perpendicular to the closing direction; x = A (1 - cos wt)",
        "presentation": "yaw about the vertical through the grasp centre: "
                        "rotation axis radial before rotate, tangential before shake",
        "present_speed_deg_s": PRESENT_SPEED_DEG,
        "present_tilt_deg": PRESENT_TILT_DEG,
        "wrist_margin_deg": WRIST_MARGIN_DEG,
        "settle_duration_s": SETTLE_DURATION,
        "touch_distance_m": TOUCH_DISTANCE,
        "drop_grace_s": DROP_GRACE,
        "held": "both fingers touch the object and the table does not",
        "physics_hz": C.PHYSICS_HZ,
        "solver_iterations": C.SOLVER_ITERATIONS,
        "lateral_friction": C.LATERAL_FRICTION,
        "spinning_friction": C.SPINNING_FRICTION,
        "friction_anchors": True,
        "gravity_m_s2": C.GRAVITY,
        "default_density_kg_m3": C.OBJECT_DENSITY,
        "arm_max_joint_velocity_deg_s": list(ARM_MAX_JOINT_VELOCITY_DEG),
        "arm_max_joint_torque_nm": list(ARM_MAX_JOINT_TORQUE),
        "arm_position_gain": ARM_POSITION_GAIN,
        "arm_shake": "joint-space plan: protocol A and cycles at the highest w' <= w the "
                     "iiwa's joint speeds and torques allow, over presentation yaws about the "
                     "vertical; w' recorded per trial",
        "arm_speed_margin": ARM_SPEED_MARGIN,
        "arm_torque_margin": ARM_TORQUE_MARGIN,
        "arm_joint_margin_deg": ARM_JOINT_MARGIN_DEG,
        "shake_yaw_step_deg": SHAKE_YAW_STEP_DEG,
        "shake_refine_candidates": SHAKE_REFINE_CANDIDATES,
        "shake_refine_levels": SHAKE_REFINE_LEVELS,
        "shake_omega_tie": SHAKE_OMEGA_TIE,
        "shake_search_samples": SHAKE_SEARCH_SAMPLES,
        "shake_plan_samples": SHAKE_PLAN_SAMPLES,
        "shake_min_stroke_m": SHAKE_MIN_STROKE,
        "floating_max_force_n": FLOATING_MAX_FORCE,
    }
