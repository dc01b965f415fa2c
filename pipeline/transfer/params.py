"""The transfer stage's tunables, one frozen dataclass with every default, range and help
text (a `pipeline.params.Params`: checked on construction, JSON-able by `to_dict` or
`dataclasses.asdict`). Sizes of the hand come from the `GripperModel` (pipeline/grasp.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pipeline.errors import InvalidInputError
from pipeline.grasp import GRASP_IK_POSITION_TOLERANCE, GRASP_IK_ROTATION_TOLERANCE_DEG, PAD_MARGIN
from pipeline.params import Params, param

VERSION = 1


@dataclass(frozen=True)
class TransferParams(Params):
    """How grasps are transferred, checked and re-planned (metres, degrees as named).

    Eq. 3 (paper §III-D) is solved over a 6-D change δ = (δt, δθ) of the Kabsch pose, δt a
    translation and δθ a rotation vector, both in the grasp's own tcp frame:

        cost(δ) = mu_1 Σ_j ‖p_c(j) − p_Y(j)‖ + mu_2 ε(δ) + Ψ(δ)
        ε(δ)    = (‖δt‖² + (rotation_scale ‖δθ‖)²) / change_scale

    mu_1, mu_2        : the paper's weights (0.2, 0.8)
    change_scale      : m. ε is quadratic, equal to the change itself at this size. A linear
                        ε would never let the grasp move: sliding both contacts by d lowers
                        the contact term by at most 2 mu_1 d = 0.4 d < mu_2 d = 0.8 d. With
                        the defaults a pure offset d between p_c and p_Y is corrected by up
                        to mu_1 change_scale / mu_2 = 5 mm.
    rotation_scale    : m/rad; a turn θ counts as a shift of rotation_scale · θ (about how
                        far the ends of the pads move)
    penalty           : Ψ per failed check (gripper in the target or the table, a finger
                        closing on nothing, a contact at a fingertip) plus penalty × penetration
                        depth / change_scale, so the search can climb out of a shallow collision
    pad_margin        : m; a contact within this of a fingertip fails: the planner's own rule
                        (PAD_MARGIN). Without it eq. 3 followed a p_Y that map error put on
                        the pliers' handle edge until the fingertips alone held the handle
    max_shift, max_rotation_deg : bounds of each component of δt (m) and δθ: a local change
    shift_step, rotation_step_deg : the pattern search's first steps; it halves them and
                        stops below min_shift_step, min_rotation_step_deg
    max_evaluations   : eq. 3 evaluations per grasp at most (geometry only, see replan.py)
    position_tolerance, rotation_tolerance_deg : IK must reach pre-grasp and grasp this close
                        (PyBullet's IK alone leaves ~25 mm; pipeline.sim.solve_ik refines it)
    max_joint_step    : rad, largest joint change from pre-grasp to grasp; more would mean
                        the 10 cm straight approach swings the arm through another posture
    max_grasps        : how far down the ranked list to walk
    sample_spacing    : m; the target is checked at its vertices plus face samples this
                        far apart (a pad or a box corner can meet a face between vertices);
                        also the width over which a contact's weights fade at the pad's rim
    contact_band      : m; a pad touches every point up to this far behind the first it
                        meets, and the contact is their weighted centroid (fingers.py)
    collision_margin  : m; the palm, jaws and open fingers are grown by this against the target
    table_clearance   : m; every gripper box stays this far above the table, at the grasp and
                        on the approach
    arm_clearance     : m; the arm's links stay this far from the table and the target's hull
    opening_clearance : m (default 8 mm) or None: the fingers open only to the source grasp's
                        contact width plus this on each side (at most the stroke), as a real
                        PG 70 is commanded to a pre-grasp width, so that they fit between
                        neighbouring parts (the closed pliers' handles are 10-25 mm apart: fully
                        open, the outer finger lands on the other handle); None opens them
                        fully. It is TransferResult.opening, which the evaluate stage executes.
    source_contacts   : where eq. 3's p_Y comes from. "model": the paper's p_X, where this
                        closing model puts the pads on the source at g_i; c_j its nearest
                        source vertex and p_Y = V_2[p2p_12[c_j]] plus p_X's offset from
                        V_1[c_j] turned by T_21 (so p_c and p_Y are found the same way and
                        not rounded to vertices). "planner": c_j = GraspSet.contact_vertices
                        and p_Y = V_2[p2p_12[c_j]], DESIGN §1.1 as written. A planner's
                        nominal contact can lie several mm from where the pad first touches
                        (a 20 mm wide pad meets a tapering handle at its widest), and
                        re-planning would then chase that gap even under an exact map.
    """

    mu_1: float = param(0.2, lo=0.0, hi=1e12, help="weight of the contact term of eq. 3")
    mu_2: float = param(0.8, lo=0.0, hi=1e12, help="weight of the pose change ε of eq. 3")
    change_scale: float = param(0.02, lo=0.0, hi=1.0, lo_open=True,
                                help="ε = (|dt|^2 + (rotation_scale |dθ|)^2) / change_scale (m)")
    rotation_scale: float = param(0.05, lo=0.0, hi=1.0, lo_open=True, help="metres per radian in ε")
    penalty: float = param(1.0, lo=0.0, hi=1e6, lo_open=True, help="Ψ per failed check")
    max_shift: float = param(0.008, lo=0.0, hi=0.05, help="re-planning bound per translation axis (m)")
    max_rotation_deg: float = param(6.0, lo=0.0, hi=45.0, help="re-planning bound per rotation axis (deg)")
    shift_step: float = param(0.002, lo=0.0, hi=0.05, lo_open=True, help="first translation step (m)")
    rotation_step_deg: float = param(2.0, lo=0.0, hi=45.0, lo_open=True, help="first rotation step (deg)")
    min_shift_step: float = param(0.00025, lo=0.0, hi=0.05, lo_open=True, help="smallest translation step (m)")
    min_rotation_step_deg: float = param(0.25, lo=0.0, hi=45.0, lo_open=True, help="smallest rotation step (deg)")
    max_evaluations: int = param(400, lo=1, hi=100_000, help="eq. 3 evaluations per grasp at most")
    position_tolerance: float = param(GRASP_IK_POSITION_TOLERANCE, lo=0.0, hi=0.1, lo_open=True,
                                      help="IK position tolerance (m)")
    rotation_tolerance_deg: float = param(GRASP_IK_ROTATION_TOLERANCE_DEG, lo=0.0, hi=180.0, lo_open=True,
                                          help="IK rotation tolerance (deg)")
    max_joint_step: float = param(1.0, lo=0.0, hi=2 * math.pi, lo_open=True,
                                  help="largest joint change from pre-grasp to grasp (rad)")
    max_grasps: int = param(50, lo=1, hi=100_000, help="how far down the ranked list to walk")
    sample_spacing: float = param(0.002, lo=0.0, hi=0.05, lo_open=True, help="face sample spacing on the target (m)")
    contact_band: float = param(0.0005, lo=0.0, hi=0.01,
                                help="a pad touches what lies this close behind its first contact (m)")
    collision_margin: float = param(0.001, lo=0.0, hi=0.02, help="gripper boxes grown by this (m)")
    pad_margin: float = param(PAD_MARGIN, lo=0.0, hi=0.029, help="a contact stays this far from the fingertip (m)")
    table_clearance: float = param(0.002, lo=0.0, hi=0.05, help="gripper boxes stay this far above the table (m)")
    arm_clearance: float = param(0.005, lo=0.0, hi=0.1, help="arm links stay this far from table and target (m)")
    opening_clearance: float | None = param(0.008, lo=0.0, hi=0.1,
                                            help="open to the grasp width plus this per side (m); None: fully")
    kabsch_sigma: float = param(0.05, lo=0.0, hi=1.0,
                                help="0: eq. 2 over the whole region (the paper's); > 0: per grasp, the region's "
                                     "pairs weighted by a Gaussian of this width (m) about its contacts")
    source_contacts: str = param("model", choices=("model", "planner"),
                                 help="eq. 3's c_j: where the closing model touches the source, or the planner's")

    def check(self) -> None:
        if self.min_shift_step > self.shift_step or self.min_rotation_step_deg > self.rotation_step_deg:
            raise InvalidInputError("min_shift_step and min_rotation_step_deg must not exceed "
                                    "shift_step and rotation_step_deg")
