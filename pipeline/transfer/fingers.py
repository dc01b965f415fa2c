"""The finger-closing model: where the pads of the parallel gripper first touch a surface.

Frames as in `pipeline.grasp`: tcp x is the closing direction, finger a on the +x side,
finger b on the −x side, pads `pad_width` wide (y) and `finger_length` long (z). Each
finger closes on its own from `opening / 2` towards the centre plane x = 0 (the simulated
PG 70's fingers are independent, force-limited motors), and the jaw under it moves with it,
so a finger meets whatever lies in the prism its pad and jaw sweep on its own side of the
centre plane. A finger whose prism is empty closes on nothing: the object would be pushed
by the other finger, not pinched.
"""

from __future__ import annotations

import numpy as np

from pipeline.errors import InvalidInputError
from pipeline.grasp import GRIPPER, GripperModel
from pipeline.sim.transforms import invert, transform_points
from pipeline.transfer.params import TransferParams

VERSION = 1

SIDES = ("a", "b")
_SIGN = (1.0, -1.0)  # finger a closes from +x, b from -x
_MOVING_PARTS = ("finger", "jaw")


def closing_regions(opening: float, gripper: GripperModel = GRIPPER) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(centre (3,), half (3,))]: boxes in the tcp frame holding everything the closing
    pads and jaws of both fingers sweep from `opening` to the centre plane."""
    boxes = gripper.boxes(opening)
    out = []
    for part in _MOVING_PARTS:
        box = boxes[f"{part}_a"]
        out.append((np.array([0.0, box.centre[1], box.centre[2]]),
                    np.array([opening / 2.0, box.half[1], box.half[2]])))
    return out


def contacts_in_tcp(points_tcp: np.ndarray, opening: float, gripper: GripperModel = GRIPPER,
                    band: float = TransferParams.contact_band, edge: float = TransferParams.sample_spacing, *,
                    regions=None) -> tuple[np.ndarray, np.ndarray]:
    """(contacts (2, 3) float64, hit (2,) bool), all in the tcp frame; rows a, b.

    points_tcp : (n, 3) float64 surface points in the tcp frame, about `edge` apart
    opening    : m, the pad-to-pad distance the fingers close from
    band       : m; a pad touches every point up to `band` behind the first one it meets
                 (a flat pad on a flat or ruled patch touches a patch, not a point)
    edge       : m; the contact is the weighted centroid of the touched points, their
                 weights falling to 0 over `edge` towards the footprint's rim and over
                 `band` behind the first touch, so it moves continuously with the pose
                 instead of jumping as sample rows cross the rim (a staircase an
                 optimizer would stall on)
    regions    : `closing_regions(opening, gripper)`, when the caller has it already
    A row of a finger that closes on nothing is NaN.
    """
    contacts = np.full((2, 3), np.nan)
    hit = np.zeros(2, dtype=bool)
    # depth inside the pads' and jaws' footprint, in y and z (m); all regions span x in
    # [-opening / 2, opening / 2], where the travel decides
    rim = np.full(len(points_tcp), -np.inf)
    for centre, half in regions if regions is not None else closing_regions(opening, gripper):
        rim = np.maximum(rim, np.minimum(half[1] - np.abs(points_tcp[:, 1] - centre[1]),
                                         half[2] - np.abs(points_tcp[:, 2] - centre[2])))
    near = np.flatnonzero((rim >= 0.0) & (np.abs(points_tcp[:, 0]) <= opening / 2.0))
    w_rim = np.clip(rim[near] / edge, 0.0, 1.0) if edge > 0 else np.ones(len(near))
    for k, sign in enumerate(_SIGN):
        travel = sign * points_tcp[near, 0]  # distance from the centre plane on this finger's side
        mine = travel >= 0.0
        if not mine.any():
            continue
        first = travel[mine].max()
        behind = first - travel
        touched = mine & (behind <= band)
        w = w_rim[touched] * (np.clip(1.0 - behind[touched] / band, 0.0, 1.0) if band > 0 else 1.0)
        p = points_tcp[near[touched]]
        contacts[k] = (w @ p) / w.sum() if w.sum() > 0 else p.mean(axis=0)
        hit[k] = True
    return contacts, hit


def finger_contacts(points, mesh_from_tcp, opening: float = GRIPPER.stroke,
                    gripper: GripperModel = GRIPPER, *,
                    band: float = TransferParams.contact_band,
                    edge: float = TransferParams.sample_spacing) -> tuple[np.ndarray, np.ndarray]:
    """Where each pad first touches the surface as the fingers close — p_c of eq. 3.

    points        : (n, 3) float64 surface points in the mesh frame (vertices plus face
                    samples: a pad can touch a face between vertices)
    mesh_from_tcp : (4, 4) float64 grasp pose in the same frame
    opening       : m, pad-to-pad distance the fingers close from, in [0, stroke]
    returns (contacts (2, 3) float64 in the mesh frame, NaN rows where a finger closes on
    nothing; hit (2,) bool), rows finger a (+x) then finger b (−x).
    """
    points = np.asarray(points, dtype=np.float64)
    mesh_from_tcp = np.asarray(mesh_from_tcp, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InvalidInputError(f"points must have shape (n, 3), got {points.shape}")
    if mesh_from_tcp.shape != (4, 4) or not np.isfinite(mesh_from_tcp).all():
        raise InvalidInputError("mesh_from_tcp must be a finite (4, 4) transform")
    contacts_tcp, hit = contacts_in_tcp(transform_points(invert(mesh_from_tcp), points), opening, gripper,
                                        band, edge)
    contacts = np.full((2, 3), np.nan)
    contacts[hit] = transform_points(mesh_from_tcp, contacts_tcp[hit])
    return contacts, hit
