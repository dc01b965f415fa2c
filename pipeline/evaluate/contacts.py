"""What the fingers touch, whether the object is held, how far it slipped, which part.

Contact queries read the contact manifolds of the last simulation step (no extra
collision detection). The hand is any `RobotHandles` with finger joints (the iiwa's or
the floating gripper's); a finger's joint index is its link index.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from pipeline.errors import InvalidInputError
from pipeline.evaluate import protocol as P
from pipeline.sim.robot import RobotHandles
from pipeline.sim.transforms import invert, rotation_angle, transform_points

VERSION = 1


def _points(client: int, body_a: int, body_b: int, link_a: int | None = None) -> list:
    import pybullet as pb

    kw = {} if link_a is None else {"linkIndexA": link_a}
    return [pt for pt in pb.getContactPoints(body_a, body_b, physicsClientId=client, **kw)
            if pt[8] <= P.TOUCH_DISTANCE]


def fingers_touching(client: int, hand: RobotHandles, obj: int) -> np.ndarray:
    """(2,) bool: finger a, finger b touches body `obj`."""
    links = {pt[3] for pt in _points(client, hand.body, obj)}  # one query, every link
    return np.array([link in links for link in hand.finger_joints])


def touching(client: int, body_a: int, body_b: int) -> bool:
    """Whether any link of `body_a` touches `body_b`."""
    return bool(_points(client, body_a, body_b))


def step_contacts(client: int, hand: RobotHandles, obj: int, table: int) -> tuple[bool, bool]:
    """(any finger touches body `obj`, any link of the hand's body touches `table`): what
    the trial checks every step, from one contact query (the same points as
    `fingers_touching(...).any()` and `touching(hand.body, table)`)."""
    import pybullet as pb

    fingers = hand.finger_joints
    on_object = on_table = False
    for pt in pb.getContactPoints(hand.body, physicsClientId=client):
        if pt[8] <= P.TOUCH_DISTANCE:
            if pt[2] == table:
                on_table = True
            elif pt[2] == obj and pt[3] in fingers:
                on_object = True
    return on_object, on_table


def is_held(client: int, hand: RobotHandles, obj: int, table: int) -> bool:
    """Held: both fingers touch the object and the table does not (DESIGN §1.1)."""
    return bool(fingers_touching(client, hand, obj).all()) and not touching(client, obj, table)


def finger_contacts(client: int, hand: RobotHandles, obj: int) -> np.ndarray:
    """(2, 3) float64 base frame: where finger a and finger b touch the object (the mean of
    the contact points on the object's surface, weighted by normal force); NaN rows for a
    finger that does not touch."""
    out = np.full((2, 3), np.nan)
    for k, link in enumerate(hand.finger_joints):
        pts = _points(client, hand.body, obj, link)
        if not pts:
            continue
        where = np.array([pt[6] for pt in pts])  # positionOnB: on the object
        force = np.array([max(pt[9], 0.0) for pt in pts])
        w = force if force.sum() > 0 else np.ones(len(pts))
        out[k] = (w[:, None] * where).sum(0) / w.sum()
    return out


def nearest_vertices(vertices: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(k,) int64: the nearest of `vertices` ((n, 3)) to each of `points` ((k, 3), same
    frame); -1 for a NaN point."""
    points = np.asarray(points, np.float64)
    out = np.full(len(points), -1, dtype=np.int64)
    ok = np.isfinite(points).all(axis=1)
    if ok.any():
        out[ok] = cKDTree(vertices).query(points[ok])[1]
    return out


def part_hit(footprint: np.ndarray | None, vertices: np.ndarray) -> bool | None:
    """Part accuracy: both contact vertices ((2,) int64, -1 = none) inside `footprint`
    ((n,) bool over template vertices); None when there is no footprint to judge."""
    if footprint is None:
        return None
    return bool((vertices >= 0).all() and footprint[vertices].all())


def region_footprint(source_template, region_1, model_vertices) -> np.ndarray:
    """(n_template,) bool: the region's footprint on the object's template — every
    template vertex whose nearest source vertex, by position on the model, lies in the
    region (docs/architecture.md, "Conventions"). Evaluation only: it reads ground truth.

    source_template : (n1,) int, each source mesh vertex's template vertex
    region_1        : (n1,) bool, the chosen region on the source mesh
    model_vertices  : (n_template, 3) float, the template at the model pose (deformation 0)
    """
    from scipy.spatial import cKDTree

    t1 = np.asarray(source_template, dtype=np.int64)
    region_1 = np.asarray(region_1, dtype=bool)
    x0 = np.asarray(model_vertices, dtype=np.float64)
    if t1.shape != region_1.shape or t1.ndim != 1:
        raise InvalidInputError(f"source_template {t1.shape} and region {region_1.shape} must be equal 1-D shapes")
    if t1.size and (t1.min() < 0 or t1.max() >= len(x0)):
        raise InvalidInputError(f"source_template must index the {len(x0)} template vertices")
    nearest_source = cKDTree(x0[t1]).query(x0, k=1)[1]
    return region_1[nearest_source]


def check_footprint(footprint, n_vertices: int) -> np.ndarray | None:
    """The footprint as a (n_vertices,) bool array, or None; a ValueError if misshapen."""
    if footprint is None:
        return None
    f = np.asarray(footprint)
    if f.dtype != np.bool_ or f.shape != (n_vertices,):
        raise InvalidInputError(
            f"footprint must be a ({n_vertices},) bool mask over the mesh's vertices, "
            f"got {f.dtype} {f.shape}")
    return f


def slip(tcp_from_object_ref: np.ndarray, tcp_from_object: np.ndarray) -> tuple[float, float]:
    """(mm, deg): how far the object moved in the hand since the reference.

    The translation is that of the material point that was at the grasp centre (the tcp
    origin) at the reference, so a rotation about the grasp does not count as a
    translation however far the object's own origin is from the grasp.
    """
    object_from_centre = invert(tcp_from_object_ref)[:3, 3]
    moved = transform_points(tcp_from_object, object_from_centre[None])[0]
    angle = rotation_angle(tcp_from_object_ref[:3, :3], tcp_from_object[:3, :3])
    return 1e3 * float(np.linalg.norm(moved)), float(np.degrees(angle))
