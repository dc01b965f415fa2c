"""Modular pipe with a gate valve and hand wheel, lying on its flanges.

Three straight modules joined by two flexible bellows elbows (70 and 100 mm), all with
their centreline in one horizontal plane at flange height. A valve body in the middle of the centre module
carries a vertical stem and a horizontal hand wheel (hub, three spokes, rim) on top. The
inlet module (S1, 65 mm) ends in a blind flange and carries a pressure gauge (a vertical
dial on a stem, facing the inside of the model's U); the outlet module (S3, 105 mm) ends
in a domed pipe cap and carries a capped tee branch pointing out to its right. A spinner
knob stands on the wheel's rim between two spokes. The template is an implicit smooth union meshed once; a deformation changes only the bend
angles of the two bellows (the centreline curvature, `curves.py`): every vertex keeps its
centreline coordinates (arclength, lateral offset, height), so the straight modules with
their fittings and the valve move rigidly and the bellows bend along their axis.

Why the fittings (the correspondence depends on them): a straight round pipe is
intrinsically a flat cylinder, so nothing on a plain module says how far round its axis
a point lies, and with equal end modules and a centred valve only the wheel's three
spokes broke a half turn of the whole pipe. Different module lengths, different end
fittings and one off-axis fitting per end module (10–30 mm features, well above a depth
scan's noise) leave no rotation of a module or of the pipe that maps it onto itself;
the knob does the same for the wheel, which the round stem would otherwise let turn by
a third of a turn at little cost. The bellows differ in length because a depth scan
smooths their 1.8 mm corrugations away: two equal smooth elbows bent by different angles
were matched swapped on scanned meshes (main's scan + Poisson stage, d4: error 0.22).
"""

from __future__ import annotations

import functools

import numpy as np

from pipeline.objects import curves, implicit
from pipeline.objects.common import Template, rest_on_table

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1

NAME = "pipe"
DESCRIPTION = (
    "24 mm modular pipe, two bellows elbows (70, 100 mm), gate valve with a 103 mm hand wheel (spinner knob), "
    "pressure gauge on the inlet, capped tee on the outlet"
)
PART_NAMES = ("body", "wheel")
REGION_PART = "wheel"

GRID = 0.0044
R_PIPE = 0.012
R_FLANGE, T_FLANGE = 0.022, 0.008
Z_C = R_FLANGE  # centreline height: the flanges rest on the table
BELLOWS_DEPTH, BELLOWS_PITCH = 0.0018, 0.009
#: Arclength layout: straight S1, bellows J1, straight S2 (valve), bellows J2, straight S3.
#: The two bellows differ in length too: a scan smooths their corrugations away, and two
#: equal smooth elbows bent by different angles were matched swapped.
L_S1, L_J1, L_S2, L_J2, L_S3 = 0.065, 0.070, 0.150, 0.100, 0.105
S_J1 = L_S1
S_S2 = S_J1 + L_J1
S_J2 = S_S2 + L_S2
S_S3 = S_J2 + L_J2
S_END = S_S3 + L_S3
S_VALVE = S_S2 + L_S2 / 2
#: Flanges: the blind flange at the inlet end and one on each side of both bellows.
FLANGE_AT = (T_FLANGE / 2, S_J1 - 0.006, S_S2 + 0.006, S_J2 - 0.006, S_S3 + 0.006)
R_CAP, L_CAP = 0.016, 0.020  # domed pipe cap closing the outlet end
#: Pressure gauge on S1: stem up from the pipe, dial (a vertical disk facing +u) on top.
S_GAUGE, R_GAUGE_STEM, R_DIAL, T_DIAL = L_S1 / 2, 0.006, 0.016, 0.010
Z_DIAL = Z_C + 0.046
#: Tee branch on S3, horizontal, to the right of the pipe (-u), closed by a cap.
S_TEE, R_TEE, TEE_LEN, R_TEE_CAP, L_TEE_CAP = S_S3 + 0.058, 0.009, 0.036, 0.012, 0.014
R_VALVE = 0.019
STEM_TOP = Z_C + 0.070
Z_WHEEL = Z_C + 0.078
R_RIM, T_RIM = 0.044, 0.0075  # rim centre radius and tube radius (15 mm thick: graspable)
R_HUB, R_SPOKE = 0.012, 0.0055
SPOKE_ANGLE = 0.3  # angle of the first spoke from +x in the model (rad)
R_KNOB, KNOB_LEN = 0.0065, 0.022  # spinner knob standing on the rim
WHEEL_LABEL_Z = Z_WHEEL - 0.010  # the wheel part: hub, spokes and rim above the stem

#: Bend angles (J1, J2) in degrees per deformation; positive turns left.
POSES = ((90.0, 90.0), (135.0, -45.0), (90.0, -90.0), (-60.0, 60.0), (20.0, -100.0))
DEFORMATION_DESCRIPTIONS = (
    "U: both elbows at 90° (model)",
    "elbows at 135° and -45°",
    "Z: elbows at 90° and -90°",
    "elbows at -60° and 60° (offset run)",
    "elbows at 20° and -100°",
)


def _curvature(s: np.ndarray, j1: float, j2: float) -> np.ndarray:
    ramp = 0.015
    return curves.turn(s, S_J1, S_S2, np.radians(j1), ramp) + curves.turn(s, S_J2, S_S3, np.radians(j2), ramp)


def _curve(j1: float, j2: float) -> curves.PlanarCurve:
    grid = curves.arclength_grid(S_END)
    return curves.integrate_curvature(grid, _curvature(grid, j1, j2))


def _tube_radius(s: np.ndarray) -> np.ndarray:
    """Pipe radius along the arclength: plain, corrugated on the bellows."""
    r = np.full_like(s, R_PIPE)
    for a, length in ((S_J1, L_J1), (S_J2, L_J2)):
        inside = (s > a) & (s < a + length)
        wave = 0.5 * (1 - np.cos(2 * np.pi * (s - a) / BELLOWS_PITCH))
        r = np.where(inside, R_PIPE + BELLOWS_DEPTH * wave, r)
    return r


@functools.lru_cache(maxsize=1)
def _centreline_tree():
    """The model centreline and a KD-tree of its samples at centreline height."""
    from scipy.spatial import cKDTree

    curve = _curve(*POSES[0])
    return curve, cKDTree(np.column_stack([curve.xy, np.full(len(curve.s), Z_C)]))


def _frame(curve: curves.PlanarCurve, s_at: float):
    """Point (3,) on the model centreline at arclength s_at, its unit tangent t (3,) and
    left normal n (3,) in the table plane."""
    x, y = np.interp(s_at, curve.s, curve.xy[:, 0]), np.interp(s_at, curve.s, curve.xy[:, 1])
    th = np.interp(s_at, curve.s, curve.heading)
    return np.array([x, y, Z_C]), np.array([np.cos(th), np.sin(th), 0.0]), np.array([-np.sin(th), np.cos(th), 0.0])


def _fittings(p: np.ndarray, curve: curves.PlanarCurve) -> list[np.ndarray]:
    """Distances to the end cap, the gauge and the tee (the off-axis end-module fittings)."""
    up = np.array([0.0, 0.0, 1.0])
    c, t, _ = _frame(curve, S_END)
    out = [implicit.rounded_cylinder(p, c - t * L_CAP, c + t * 0.004, R_CAP, 0.007)]
    c, t, n = _frame(curve, S_GAUGE)
    dial_c = c + up * (Z_DIAL - Z_C)
    out.append(implicit.capsule(p, c, dial_c, R_GAUGE_STEM))
    out.append(implicit.rounded_cylinder(p, dial_c - n * T_DIAL / 2, dial_c + n * T_DIAL / 2, R_DIAL, 0.003))
    c, t, n = _frame(curve, S_TEE)
    end = c - n * TEE_LEN
    out.append(implicit.capsule(p, c, end, R_TEE))
    out.append(implicit.rounded_cylinder(p, end - n * (L_TEE_CAP - R_TEE_CAP * 0.3), end + n * R_TEE_CAP * 0.3, R_TEE_CAP, 0.004))
    return out


def _sdf(p: np.ndarray) -> np.ndarray:
    curve, tree = _centreline_tree()
    dist, j = tree.query(p)
    # Beyond the ends the nearest sample is an end point: the blind flange and the cap close it.
    tube = dist - _tube_radius(curve.s[j])
    pieces = [tube]
    for s_f in FLANGE_AT:
        ctr, t, _ = _frame(curve, s_f)
        t = t * T_FLANGE / 2
        pieces.append(implicit.rounded_cylinder(p, ctr - t, ctr + t, R_FLANGE, 0.002))
    pieces += _fittings(p, curve)
    valve_c = _frame(curve, S_VALVE)[0][:2]
    vz = lambda z: (valve_c[0], valve_c[1], z)  # noqa: E731 - a point on the stem axis
    pieces.append(implicit.sphere(p, vz(Z_C + 0.004), R_VALVE))
    pieces.append(implicit.capsule(p, vz(Z_C), vz(STEM_TOP), 0.0065))
    body = implicit.smooth_union_all(pieces, 0.004)
    wheel = [
        implicit.rounded_cylinder(p, vz(Z_WHEEL - 0.008), vz(Z_WHEEL + 0.007), R_HUB, 0.003),
        implicit.torus_z(p, vz(Z_WHEEL), R_RIM, T_RIM),
    ]
    for k in range(3):
        a = 2 * np.pi * k / 3 + SPOKE_ANGLE
        end = (valve_c[0] + R_RIM * np.cos(a), valve_c[1] + R_RIM * np.sin(a), Z_WHEEL)
        wheel.append(implicit.capsule(p, vz(Z_WHEEL), end, R_SPOKE))
    # Spinner knob on the rim between two spokes: breaks the wheel's three-fold symmetry.
    a = SPOKE_ANGLE + np.pi / 3
    knob = np.array([valve_c[0] + R_RIM * np.cos(a), valve_c[1] + R_RIM * np.sin(a), Z_WHEEL])
    wheel.append(implicit.capsule(p, knob, knob + (0, 0, KNOB_LEN), R_KNOB))
    return implicit.smooth_union(body, implicit.smooth_union_all(wheel, 0.004), 0.004)


@functools.lru_cache(maxsize=1)
def _material():
    """Template faces, labels and each vertex's centreline coordinates (s, u, w)."""
    curve = _curve(*POSES[0])
    margin = TEE_LEN + R_TEE_CAP + 0.01  # the widest thing off the centreline
    lo, hi = curve.xy.min(0) - margin, curve.xy.max(0) + margin
    v, f = implicit.mesh_sdf(_sdf, (lo[0], lo[1], -0.002), (hi[0], hi[1], Z_WHEEL + KNOB_LEN + R_KNOB + 0.005), GRID)
    s, u = curves.project(curve, v[:, :2])
    # Off-axis fittings ride with their own module: project their vertices onto that
    # module's samples only, so each moves rigidly with it (the valve with S2, the gauge
    # with S1, the tee with S3) and none is torn between modules.
    valve_xy = _frame(curve, S_VALVE)[0][:2]
    high = v[:, 2] > Z_C + R_PIPE + 0.003
    near_valve = np.hypot(*(v[:, :2] - valve_xy).T) < R_RIM + T_RIM + 0.01
    c_tee, _, n_tee = _frame(curve, S_TEE)
    tee = ((v - c_tee) @ -n_tee > R_PIPE + 0.002) & (np.linalg.norm(v[:, :2] - c_tee[:2], axis=1) < TEE_LEN + 0.02)
    gauge = high & (np.linalg.norm(v[:, :2] - _frame(curve, S_GAUGE)[0][:2], axis=1) < R_DIAL + 0.004)
    owners = (
        (high & near_valve, (curve.s > S_S2) & (curve.s < S_J2)),
        (gauge, curve.s < S_J1),
        (tee, curve.s > S_S3),
    )
    for mask, samples in owners:
        s[mask], u[mask] = curves.project(curve, v[mask, :2], samples)
    w = v[:, 2].copy()
    labels = (v[:, 2] > WHEEL_LABEL_Z).astype(np.int16)
    for a in (f, labels, s, u, w):
        a.setflags(write=False)
    return f, labels, s, u, w


def template() -> Template:
    f, labels, *_ = _material()
    return Template(deformed_vertices(0), f, labels, PART_NAMES)


def deformed_vertices(k: int) -> np.ndarray:
    _, _, s, u, w = _material()
    return rest_on_table(curves.place(_curve(*POSES[k]), s, u, w))
