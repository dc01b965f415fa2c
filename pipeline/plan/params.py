"""The planner's tunables, one frozen dataclass with every default, range and help text
(a `pipeline.params.Params`: checked on construction, JSON-able by `to_dict` or
`dataclasses.asdict`). Sizes of the hand (finger radius, pads, palm, stroke, friction)
are not here: they come from the `GripperModel` (pipeline/grasp.py), so there is one
source for each number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pipeline.errors import InvalidInputError
from pipeline.grasp import PAD_MARGIN
from pipeline.params import Params, param

#: Bump when this module's results change (it enters the plan stage's cache key).
VERSION = 1


@dataclass(frozen=True)
class PlanParams(Params):
    """Parameters of the LoCoMo planner (metres, degrees, dimensionless ratios).

    voxel            : cloud down-sampling (m): one point and one outward normal per
                       occupied voxel of this size. A finger disk (the gripper's
                       contact_radius) then holds about pi (r / voxel)^2 ≈ 35 points.
    sigma            : LoCoMo's Gaussian width, as a fraction of the gripper's
                       contact_radius: the metric is exp(-|m|^2 / (2 (sigma r)^2)) for a
                       zero-moment shift m. 0.2 puts a 90° box edge (|m| ≈ 0.3 r) near 0.3
                       and a flat face at 1.
    orientations     : approach directions tried about each contact axis, evenly spaced
                       over a full turn starting from the most downward one.
    max_pairs        : antipodal pairs considered at most, the likeliest by their flat-finger
                       score: a region is a few thousand points, a whole mesh may hold a
                       million pairs, of which the collision tests would reach a few.
    depths           : tcp positions tried along each approach, evenly from the deepest
                       the table allows (contacts on the pads' centre line when it
                       allows it) to the contacts pad_margin from the fingertips: deep
                       grasps hold best, shallow ones clear what lies under the contacts.
    max_grasps       : keep at most this many, best first (the transfer walks 50 down).
    table_clearance  : the lowest corner of every gripper box (fingertips, jaws, palm)
                       must stay this far above the table plane (m).
    friction_scale   : the antipodal cone's half angle is atan(friction_scale ·
                       gripper.friction): a safety factor on the pads' friction (1.0 in
                       the simulation would allow 45°, too generous for a lift, rotate
                       and shake with one pair of contacts).
    alignment_sigma_deg: the score's Gaussian width on the angles between the contact
                       normals and the closing axis: pads are flat and parallel, and a
                       face tilted to them is touched at an edge, a wedge between them
                       twists out under load well inside the friction cone.
    min_locomo       : contacts whose LoCoMo metric is below this are not considered
                       (edges, tips, thin ridges).
    stroke_margin    : the object must be at least this much narrower than the stroke on
                       each side (m), so that the open fingers pass it with room.
    min_width        : narrowest pinch considered (m).
    max_tilt_deg     : largest angle between the approach and straight down (at most 89°):
                       a robot above the table reaches from above, never from below it.
                       45° keeps the wrist comfortable; the steeper pinches it excludes
                       (e.g. diagonal pinches of the hand wheel's rim at 55°) lost the
                       object in simulation after 2 mm / 2° errors.
    pad_margin       : a contact must lie at least this far from the fingertip (m), so
                       that the pad has material under it.
    collision_margin : clearance kept between the gripper (palm, jaws, open fingers,
                       and the closing fingers' edges) and the surface (m). The boxes are
                       grown by this plus half a voxel's diagonal, the farthest a surface
                       point can be from the cloud point that stands for it.
    contact_tolerance: while closing, no other point may stand more than this (m) beyond
                       a planned contact in the pad's footprint; otherwise the pad would
                       touch there first and the planned contact is fiction.
    centre_sigma     : preference for grasps near the region's centroid rather than its
                       tips: a factor exp(-d^2 / (2 (centre_sigma · s)^2)), d the distance
                       of the grasp centre to the region's centroid, s the region's RMS
                       radius.
    lever_sigma      : preference for grasps on the side of the region nearer the
                       object's centre of mass (less torque on the grip while it is
                       rotated and shaken): the same factor of the grasp centre's distance
                       to the centre of mass beyond the region's closest approach to it.
    region_margin    : both contacts lie at least this far (m) from every mesh vertex outside
                       the region, so that the pads land on the chosen part, not on its
                       border: the map, the Kabsch fit and the re-planning move a contact by
                       a few mm on the target, and on Table I's cable (its k-means segment
                       covers part of the plug) fingers planned on the border landed beside
                       the region in 5 of 12 trials.
    min_separation   : two returned grasps differ by at least this much (m) in a contact
                       (either finger on either contact) or by half an orientation step in
                       approach, so that the ranked list offers alternatives rather than
                       the same pair at another depth; 0 keeps every such copy.
    """

    voxel: float = param(0.003, lo=0.0, hi=0.05, lo_open=True, help="cloud down-sampling (m)")
    sigma: float = param(0.2, lo=0.0, hi=10.0, lo_open=True,
                         help="LoCoMo's Gaussian width, a fraction of the finger's contact radius")
    orientations: int = param(12, lo=1, hi=360, help="approach directions tried about each contact axis")
    max_pairs: int = param(20_000, lo=1, hi=10_000_000, help="antipodal pairs considered at most, likeliest first")
    depths: int = param(3, lo=1, hi=20, help="tcp positions along the approach tried per orientation")
    max_grasps: int = param(50, lo=1, hi=100_000, help="keep at most this many, best first")
    table_clearance: float = param(0.003, lo=0.0, hi=0.05,
                                   help="every gripper box stays this far above the table (m)")
    friction_scale: float = param(0.5, lo=0.0, hi=1.0, lo_open=True,
                                  help="the antipodal cone is atan(friction_scale x the pads' friction)")
    alignment_sigma_deg: float = param(10.0, lo=0.0, hi=90.0, lo_open=True,
                                       help="how fast the score falls as a contact's normal leaves the closing axis")
    min_locomo: float = param(0.05, lo=0.0, hi=0.999, help="contacts with a lower LoCoMo metric are skipped")
    stroke_margin: float = param(0.006, lo=0.0, hi=0.05, help="room left on each side of the object (m)")
    min_width: float = param(0.002, lo=0.0, hi=0.1, help="narrowest pinch (m)")
    max_tilt_deg: float = param(45.0, lo=0.0, hi=89.0, help="largest angle of the approach from straight down")
    pad_margin: float = param(PAD_MARGIN, lo=0.0, hi=0.05, help="a contact stays this far from the fingertip (m)")
    collision_margin: float = param(0.003, lo=0.0, hi=0.02,
                                    help="clearance from the surface (m); boxes grow by it plus half a voxel diagonal")
    contact_tolerance: float = param(0.002, lo=0.0, hi=0.02,
                                     help="how far beyond a contact a point may stand in the pad's way (m)")
    centre_sigma: float = param(1.0, lo=0.0, hi=1e3, lo_open=True,
                                help="preference for the region's centre, in region RMS radii")
    lever_sigma: float = param(2.0, lo=0.0, hi=1e3, lo_open=True,
                               help="preference for the region's side nearer the centre of mass, in region RMS radii")
    min_separation: float = param(0.003, lo=0.0, hi=0.05,
                                  help="returned grasps differ by at least this in a contact (m)")
    region_margin: float = param(0.010, lo=0.0, hi=0.05,
                                 help="contacts stay this far from every mesh vertex outside the region (m)")

    @property
    def box_margin(self) -> float:
        """m: what the gripper's boxes are grown by, collision_margin plus the sampling gap."""
        return self.collision_margin + 0.5 * math.sqrt(3.0) * self.voxel

    @property
    def max_tilt(self) -> float:
        """max_tilt_deg in radians."""
        return math.radians(self.max_tilt_deg)


def check_against_gripper(params: PlanParams, gripper) -> None:
    """Refuse parameters that cannot work with this gripper (InvalidInputError)."""
    r = gripper.contact_radius
    if not params.voxel < r:
        raise InvalidInputError(
            f"voxel ({params.voxel} m) must be smaller than the gripper's contact_radius ({r} m): "
            "a finger disk would hold no neighbours"
        )
    usable = gripper.stroke - 2 * params.stroke_margin
    if not usable > params.min_width:
        raise InvalidInputError(
            f"stroke_margin ({params.stroke_margin} m per side) leaves no width above min_width "
            f"({params.min_width} m) within the gripper's {gripper.stroke} m stroke"
        )
    if not params.pad_margin < gripper.finger_length / 2:
        raise InvalidInputError(
            f"pad_margin ({params.pad_margin} m) must be shorter than half the finger ({gripper.finger_length / 2} m)"
        )
