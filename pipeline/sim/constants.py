"""Scene and protocol constants of the simulated robot cell, in one place.

Every number that changes what a scan sees or what a grasp test does lives here; a
change to any of them bumps `VERSION` (it enters the cache keys of scan, mesh and
evaluate through the stage versions that import it).

Frames
------
- **base** (the world): the KUKA iiwa's base frame. x points away from the robot over
  the table, z up. The robot is bolted to the table top, so the table-top plane is
  z = TABLE_TOP_Z = 0 in this frame.
- **object**: the dataset's object frame (resting on z = 0, footprint centred on the
  origin). `pipeline.sim.body.placement(seed)` gives `base_from_object`.
- **flange**: the iiwa's tool flange (link 7 frame shifted 45 mm along its z to the
  mounting face). z points out of the flange, along the gripper's approach.
- **ee**: the end effector = the flange (the hand-eye transform is calibrated against
  the flange, as on a real arm).
- **tcp**: the gripper's tool centre point, midway between the finger pads at the pads'
  centre height; z = approach direction, x = closing direction (finger travel).
- **camera**: OpenCV convention (x right, y down in the image, z along the optical
  axis), matching Rerun's default "RDF" pinhole convention.
"""

from __future__ import annotations

import math

import numpy as np

VERSION = 1

# --- table -------------------------------------------------------------------------
TABLE_TOP_Z = 0.0  # m, in the base frame; the robot knows this plane
TABLE_HALF_EXTENTS = (0.8, 0.8, 0.025)  # m; a box whose top face is the table top
TABLE_CENTER_XY = (0.5, 0.0)  # m; the table spans x in [-0.3, 1.3], y in [-0.8, 0.8]

# --- robot -------------------------------------------------------------------------
ROBOT_URDF = "kuka_iiwa/model.urdf"  # inside pybullet_data
ROBOT_BASE_POSITION = (0.0, 0.0, TABLE_TOP_Z)  # the base frame is the world
N_ARM_JOINTS = 7
# link_7 frame to the flange face (link_7.stl ends at z = 45 mm)
LINK7_FROM_FLANGE_Z = 0.045
# A comfortable "ready" posture looking down over the table; IK's rest pose and seed.
ARM_REST = (0.0, 0.6, 0.0, -1.4, 0.0, 1.1, 0.0)  # rad

# --- gripper (Schunk PG 70-like) ---------------------------------------------------
GRIPPER_URDF = "pg70.urdf"  # in pipeline/sim/assets
GRIPPER_STROKE = 0.068  # m, total (34 mm per finger)
GRIPPER_FINGER_TRAVEL = GRIPPER_STROKE / 2
GRIPPER_MAX_FORCE = 200.0  # N per finger, the PG 70's rated gripping force
GRIPPER_FORCE = 50.0  # N, the protocol's grip force (docs/architecture.md, "Protocol")
GRIPPER_BODY_HEIGHT = 0.095  # m, flange face to the jaw guide face
GRIPPER_JAW_HEIGHT = 0.015  # m, jaw (slide) under the body
GRIPPER_FINGER_LENGTH = 0.060  # m, finger below the jaw
GRIPPER_PAD_WIDTH = 0.020  # m, along the tcp y axis
GRIPPER_FINGER_THICKNESS = 0.010  # m, along the closing direction
# flange -> tcp: pads' centre, half-way down the fingers
FLANGE_FROM_TCP_Z = GRIPPER_BODY_HEIGHT + GRIPPER_JAW_HEIGHT + GRIPPER_FINGER_LENGTH / 2

# --- wrist camera (RealSense D435-like depth at 640 x 480) -------------------------
CAMERA_WIDTH = 640
CAMERA_HEIGHT = 480
CAMERA_VFOV_DEG = 58.0  # vertical field of view; HFOV = 73 deg at 4:3
CAMERA_NEAR = 0.10  # m, render near plane
CAMERA_FAR = 3.0  # m, render far plane
CAMERA_MIN_RANGE = 0.15  # m, depth below this is no return (D435 min-Z ~0.17 m)
CAMERA_MAX_RANGE = 1.20  # m, depth beyond this is dropped
# Hand-eye transform, flange -> camera optical frame: the camera sits on a bracket
# 75 mm to the side of the tool axis (+y of the flange), 80 mm out from the flange,
# optical axis parallel to the approach. The fingers are then > 35 deg off the optical
# axis, outside the 29 deg half field of view, so the camera never sees its own gripper.
EE_FROM_CAMERA = np.array(
    [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.075],
        [0.0, 0.0, 1.0, 0.080],
        [0.0, 0.0, 0.0, 1.0],
    ]
)
EE_FROM_CAMERA.setflags(write=False)

# Depth noise: Gaussian along the ray, sigma(z) = a + b z^2 (metres). b follows the
# stereo RMS-error model z^2 * subpixel / (f * baseline) with subpixel 0.08 px,
# f = 383 px, baseline 50 mm (D435 at 640 x 480): b = 4.2e-3 1/m; a = 0.3 mm floor.
# At 0.4 m: sigma = 1.0 mm; at 0.5 m: 1.35 mm.
DEPTH_NOISE_A = 0.3e-3  # m
DEPTH_NOISE_B = 4.2e-3  # 1/m

# --- object placement --------------------------------------------------------------
OBJECT_NOMINAL_XY = (0.6, 0.0)  # m; the object frame's origin on the table top
PLACEMENT_MAX_SHIFT = 0.005  # m, per axis, uniform
PLACEMENT_MAX_YAW_DEG = 5.0  # uniform in [-5, 5] deg
OBJECT_DENSITY = 300.0  # kg/m^3 unless the object says otherwise (docs/architecture.md, "Protocol")

# --- scan --------------------------------------------------------------------------
# Region of interest the robot crops its stitched cloud to: a box around the nominal
# object position big enough for any dataset object plus the placement noise (it is
# where the object is expected, not where it is).
WORKSPACE_MIN = (0.6 - 0.30, -0.30, TABLE_TOP_Z - 0.02)
WORKSPACE_MAX = (0.6 + 0.30, 0.30, TABLE_TOP_Z + 0.40)
SCAN_LOOK_AT = (0.6, 0.0, TABLE_TOP_Z + 0.04)  # m, the point every view looks at
# Table removal: a point is table when its height above the known plane is below
# max(TABLE_CUT_MIN, TABLE_CUT_SIGMAS * sigma_h), sigma_h being the depth noise mapped
# onto the plane normal along the pixel's ray.
TABLE_CUT_MIN = 0.002  # m
TABLE_CUT_SIGMAS = 4.0
SCAN_VOXEL = 0.002  # m, voxel down-sampling of the stitched cloud
IK_POSITION_TOLERANCE = 0.002  # m, a view counts as reached below this ...
IK_ROTATION_TOLERANCE_DEG = 1.0  # ... and this
MIN_VIEWS = 8  # fewer reachable views than this is an error

# The 15 scan viewpoints: (azimuth deg about the look-at point, 0 = +x, away from the
# robot; elevation deg above the table; distance m to the look-at point). The object is
# 0.6 m from the base, so the iiwa cannot look back at it from low down on the far side
# (the wrist would be ~1 m out) nor from low down on the near side (the arm cannot fold
# that tight): the far side is seen from 65 deg up, the near side from above and from
# the flanks; low views are on the flanks. All 15 are reachable without collision with
# rolls from SCAN_ROLLS_DEG (checked by tests/test_scan.py); the placement noise does
# not move them, since the robot does not know it.
SCAN_VIEWS = (
    (180.0, 80.0, 0.45),
    (0.0, 65.0, 0.35),
    (90.0, 45.0, 0.50),
    (270.0, 45.0, 0.50),
    (120.0, 35.0, 0.50),
    (240.0, 35.0, 0.50),
    (30.0, 65.0, 0.35),
    (330.0, 65.0, 0.35),
    (60.0, 55.0, 0.40),
    (300.0, 55.0, 0.40),
    (150.0, 65.0, 0.50),
    (210.0, 65.0, 0.50),
    (90.0, 25.0, 0.45),
    (270.0, 25.0, 0.45),
    (180.0, 65.0, 0.45),
)
# Camera rolls about the optical axis tried in turn for a view (deg); the first one the
# arm reaches without touching the table or the object is taken.
SCAN_ROLLS_DEG = (0.0, 90.0, -90.0, 180.0, 45.0, -45.0, 135.0, -135.0)
SCAN_CLEARANCE = 0.01  # m, the arm must keep this far from table and object at a view

# --- physics (frozen: docs/architecture.md, "Protocol") ----------------------------
PHYSICS_HZ = 240
SOLVER_ITERATIONS = 150
LATERAL_FRICTION = 1.0
SPINNING_FRICTION = 0.05
GRAVITY = -9.81


def camera_intrinsics(
    width: int = CAMERA_WIDTH, height: int = CAMERA_HEIGHT, vfov_deg: float = CAMERA_VFOV_DEG
) -> np.ndarray:
    """(3, 3) float64 pinhole K, OpenCV convention (pixel centres at integer coordinates).

    Square pixels; the principal point is the image centre.
    """
    fy = (height / 2.0) / math.tan(math.radians(vfov_deg) / 2.0)
    return np.array(
        [[fy, 0.0, (width - 1) / 2.0], [0.0, fy, (height - 1) / 2.0], [0.0, 0.0, 1.0]]
    )


def depth_sigma(z):
    """Depth noise standard deviation (m) at depth z (m); any shape."""
    return DEPTH_NOISE_A + DEPTH_NOISE_B * np.square(z)
