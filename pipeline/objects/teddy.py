"""Sitting teddy bear: a smooth union of ellipsoids and capsules, posed by joint skinning.

Orientation convention (object frame): the bear sits on its flat seat at z = 0, faces −x
(towards a robot standing at −x), legs stretched forward along −x. Its own right side is
therefore +y: `right_arm` and `right_leg` lie at y > 0, `left_arm`/`left_leg` at y < 0.
The shape is mirror-symmetric about y = 0 (allowed: the orientation term of the matcher
resolves it); the arms and the legs differ in size and the legs end in feet, so no
rotation maps an arm onto a leg.

Deformations rotate the head, arms and legs about their joints. Each joint's weight is 1
on its named part, 0 on the rest of the body, harmonic in between (`skinning.py`).
"""

from __future__ import annotations

import functools

import numpy as np

from pipeline.objects import implicit, skinning
from pipeline.objects.common import Template, rest_on_table

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1

NAME = "teddy"
DESCRIPTION = "sitting teddy bear, 24 cm tall; its right arm is on the +y side (it faces -x)"
PART_NAMES = ("body", "head", "right_arm", "left_arm", "right_leg", "left_leg")
REGION_PART = "right_arm"

#: The constants below are in design units; the bear is built at SCALE of them so that
#: its head (the widest named part) still fits a 68 mm gripper (≈ 58 mm across).
SCALE = 0.62
GRID = 0.0062  # marching-cubes step in design units: ≈ edge length of the mesh
FILLET = 0.014  # smooth-union size where limbs meet the torso
SEAT_ROUND = 0.006  # rounding of the flat seat and sole edges

BODY_C, BODY_R = (0.0, 0.0, 0.066), (0.052, 0.060, 0.076)
HEAD_C, HEAD_R = (-0.004, 0.0, 0.188), 0.047
MUZZLE_C, MUZZLE_R = (-0.043, 0.0, 0.173), (0.022, 0.025, 0.018)
NOSE_C, NOSE_R = (-0.064, 0.0, 0.181), 0.008
EAR_C, EAR_R = (0.004, 0.036, 0.228), (0.011, 0.017, 0.015)
SHOULDER, HAND, ARM_R = (0.0, 0.056, 0.120), (-0.035, 0.122, 0.068), (0.020, 0.018)
HIP, FOOT, LEG_R = (-0.012, 0.037, 0.026), (-0.098, 0.046, 0.026), 0.027
SOLE_C, SOLE_R = (-0.110, 0.047, 0.036), (0.014, 0.026, 0.035)
NECK = (-0.004, 0.0, 0.146)  # head pivot
#: Labels: arm from this fraction of shoulder→hand on, leg from this fraction of hip→foot,
#: head above this height; the bands between these and the joints are skinned.
ARM_LABEL_T, LEG_LABEL_T, HEAD_LABEL_Z = 0.42, 0.45, 0.158
#: Radius of the ball about each joint inside which the body bends with the part.
JOINT_BAND = {"head": 0.05, "arm": 0.055, "leg": 0.06}
#: Waist joint: the torso bends between these heights about this pivot.
WAIST, WAIST_ZERO_Z, WAIST_ONE_Z = (0.0, 0.0, 0.045), 0.035, 0.12

#: Per deformation: joint → (axis, degrees), applied legs, arms, head, then waist (which
#: carries the head and arms with the upper torso). Arms raise sideways about ±x and swing
#: forward about +y; legs spread about ∓z; the head tilts back about +y and turns to the
#: bear's right about −z; the waist leans back about +y and twists about z.
POSES = (
    {},
    {
        "right_arm": ((1, 0.5, 0), 70),
        "left_arm": ((-1, 0.5, 0), 70),
        "head": ((0, 1, 0), 25),
        "right_leg": ((0, 0, -1), 20),
        "left_leg": ((0, 0, 1), 20),
        "waist": ((0, 1, 0), 15),
    },
    {
        "right_arm": ((0, 1, 0), 65),
        "left_arm": ((-1, 0, 0), 40),
        "head": ((0, 0, -1), 45),
        "right_leg": ((0, 0, -1), 25),
        "left_leg": ((0, 0, 1), 25),
        "waist": ((0.4, 0, -1), 30),
    },
    {
        "right_arm": ((0.3, 1, 0), 70),
        "left_arm": ((-0.3, 1, 0), 70),
        "head": ((1, 0, 0), 25),
        "right_leg": ((0, 0, -1), 28),
        "left_leg": ((0, 0, 1), 28),
        "waist": ((0, 1, 0), 18),
    },
    {
        "right_arm": ((1, 0, 0), 60),
        "left_arm": ((0, 1, 0), 60),
        "head": ((0.4, 0.5, 1), 40),
        "right_leg": ((0, 0, -1), 10),
        "left_leg": ((0, 0, 1), 30),
        "waist": ((-0.3, 0, 1), 40),
    },
)
DEFORMATION_DESCRIPTIONS = (
    "sitting, arms down (model)",
    "arms raised up and forward, head tilted back, leaning back, legs apart",
    "right arm forward, left arm half raised, head turned right, torso twisted, legs apart",
    "both arms reaching forward, head tilted sideways, leaning back, legs wide",
    "right arm raised, left arm forward, head turned and tilted, torso twisted, left leg out",
)


def _mirror(p, side: int):
    return (p[0], side * p[1], p[2])


def _sdf(p: np.ndarray) -> np.ndarray:
    """Signed distance of the bear (approximate), negative inside. p (n, 3) → (n,)."""
    head = implicit.smooth_union_all(
        [
            implicit.sphere(p, HEAD_C, HEAD_R),
            implicit.ellipsoid(p, MUZZLE_C, MUZZLE_R),
            implicit.sphere(p, NOSE_C, NOSE_R),
            implicit.ellipsoid(p, EAR_C, EAR_R),
            implicit.ellipsoid(p, _mirror(EAR_C, -1), EAR_R),
        ],
        0.008,
    )
    parts = [implicit.ellipsoid(p, BODY_C, BODY_R), head]
    for side in (1, -1):
        parts.append(implicit.capsule(p, _mirror(SHOULDER, side), _mirror(HAND, side), *ARM_R))
        leg = implicit.smooth_union(
            implicit.capsule(p, _mirror(HIP, side), _mirror(FOOT, side), LEG_R),
            implicit.ellipsoid(p, _mirror(SOLE_C, side), SOLE_R),
            0.01,
        )
        parts.append(leg)
    bear = implicit.smooth_union_all(parts, FILLET)
    # Flat seat and soles: cut everything below the table plane.
    return -implicit.smooth_union(-bear, p[:, 2], SEAT_ROUND)


def _segment_t(v: np.ndarray, a, b) -> tuple[np.ndarray, np.ndarray]:
    """Fraction t along a→b of each vertex's projection, and its distance to the axis."""
    a, b = np.asarray(a), np.asarray(b)
    ab = b - a
    t = (v - a) @ ab / (ab @ ab)
    return t, np.linalg.norm(v - a - t[:, None] * ab, axis=1)


def _joints():
    """name → (pivot (3,), part label index, band radius)."""
    out = {"head": (np.array(NECK), 1, JOINT_BAND["head"])}
    for i, side in ((2, 1), (3, -1)):
        out[PART_NAMES[i]] = (np.array(_mirror(SHOULDER, side)), i, JOINT_BAND["arm"])
    for i, side in ((4, 1), (5, -1)):
        out[PART_NAMES[i]] = (np.array(_mirror(HIP, side)), i, JOINT_BAND["leg"])
    return out


def _largest_component(mask: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n,) bool: the largest connected piece of `mask` in the mesh graph."""
    from scipy.sparse import csgraph

    from pipeline.geometry import vertex_adjacency

    idx = np.flatnonzero(mask)
    sub = vertex_adjacency(len(mask), faces)[idx][:, idx]
    _, comp = csgraph.connected_components(sub, directed=False)
    out = np.zeros_like(mask)
    out[idx[comp == np.argmax(np.bincount(comp))]] = True
    return out


def _labels(v: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n,) int16 part labels of template vertices v (design units)."""
    labels = np.zeros(len(v), dtype=np.int16)
    masks = {1: v[:, 2] > HEAD_LABEL_Z}
    for i, side in ((2, 1), (3, -1)):
        t, r = _segment_t(v, _mirror(SHOULDER, side), _mirror(HAND, side))
        radius = ARM_R[0] + (ARM_R[1] - ARM_R[0]) * np.clip(t, 0, 1)
        masks[i] = (t > ARM_LABEL_T) & (r < radius + 0.004) & (side * v[:, 1] > 0)
    for i, side in ((4, 1), (5, -1)):
        t, r = _segment_t(v, _mirror(HIP, side), _mirror(FOOT, side))
        # The whole foot (its sole sticks out of the leg capsule) belongs to the leg.
        masks[i] = (t > LEG_LABEL_T) & ((r < LEG_R + 0.012) | (t > 0.9)) & (side * v[:, 1] > 0)
    for i, m in masks.items():
        labels[_largest_component(m, faces)] = i
    return labels


def _joint_weights(v: np.ndarray, f: np.ndarray, one: np.ndarray, pivot, radius: float) -> np.ndarray:
    """Joint weights: 1 on the part `one`, 0 outside a ball about the pivot, harmonic in
    between. The ball is `radius`, grown if needed to hold the part's boundary with a
    15 mm (design) margin, so the weight never jumps from 1 to 0 across an edge."""
    from pipeline.geometry import unique_edges

    dist = np.linalg.norm(v - np.asarray(pivot), axis=1)
    e, _ = unique_edges(f)
    cut = one[e[:, 0]] != one[e[:, 1]]
    radius = max(radius, float(dist[e[cut]].max()) + 0.015)
    return skinning.harmonic_weights(len(v), f, one, ~one & (dist > radius))


@functools.lru_cache(maxsize=1)
def _rig():
    """Template vertices, faces, labels and the per-joint weights (name → (n,))."""
    v, f = implicit.mesh_sdf(_sdf, (-0.14, -0.14, -0.01), (0.07, 0.14, 0.25), GRID)
    labels = _labels(v, f)
    weights = {}
    for name, (pivot, label, radius) in _joints().items():
        weights[name] = _joint_weights(v, f, labels == label, pivot, radius)
    v = v * SCALE
    # Waist: the upper body (with head and arms) leans about WAIST; seat and legs stay.
    upper = (v[:, 2] > WAIST_ONE_Z) | np.isin(labels, (1, 2, 3))
    lower = ((v[:, 2] < WAIST_ZERO_Z) & (labels == 0)) | np.isin(labels, (4, 5))
    weights["waist"] = skinning.harmonic_weights(len(v), f, upper, lower)
    for a in (v, f, labels, *weights.values()):
        a.setflags(write=False)
    return v, f, labels, weights


def template() -> Template:
    v, f, labels, _ = _rig()
    return Template(deformed_vertices(0), f, labels, PART_NAMES)


def deformed_vertices(k: int, rest: np.ndarray | None = None) -> np.ndarray:
    """(n, 3) float64 vertices of deformation k on the table. `rest` (n, 3): other model
    vertices (a variant's, `variants.py`) posed by the same joints and weights."""
    v, _, _, weights = _rig()
    joints = _joints()
    out = (v if rest is None else rest).copy()
    for name in ("right_leg", "left_leg", "right_arm", "left_arm", "head", "waist"):
        if name not in POSES[k]:
            continue
        axis, deg = POSES[k][name]
        axis = np.asarray(axis, dtype=np.float64)
        rotvec = axis / np.linalg.norm(axis) * np.radians(deg)
        pivot = SCALE * np.asarray(WAIST if name == "waist" else joints[name][0])
        out = skinning.rotate_weighted(out, weights[name], pivot, rotvec)
    return rest_on_table(out)
