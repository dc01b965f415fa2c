"""Modular pipe with a gate valve and hand wheel, lying on its flanges.

Three straight modules joined by two flexible bellows elbows, all with their centreline
in one horizontal plane at flange height; blind flanges close both ends. A valve body in
the middle of the centre module carries a vertical stem and a horizontal hand wheel (hub,
three spokes, rim) on top. The template is an implicit smooth union meshed once; a
deformation changes only the bend angles of the two bellows (the centreline curvature,
`curves.py`): every vertex keeps its centreline coordinates (arclength, lateral offset,
height), so the straight modules, their flanges and the valve move rigidly and the
bellows bend isometrically along their axis.
"""

from __future__ import annotations

import functools

import numpy as np

from pipeline.objects import curves, implicit
from pipeline.objects.common import Template, rest_on_table

NAME = "pipe"
DESCRIPTION = "24 mm modular pipe, two bellows elbows, gate valve with a 103 mm hand wheel"
PART_NAMES = ("body", "wheel")
REGION_PART = "wheel"

GRID = 0.0042
R_PIPE = 0.012
R_FLANGE, T_FLANGE = 0.022, 0.008
Z_C = R_FLANGE  # centreline height: the flanges rest on the table
BELLOWS_DEPTH, BELLOWS_PITCH = 0.0018, 0.009
#: Arclength layout: straight S1, bellows J1, straight S2 (valve), bellows J2, straight S3.
L_S1, L_J, L_S2, L_S3 = 0.080, 0.085, 0.150, 0.080
S_J1 = L_S1
S_S2 = S_J1 + L_J
S_J2 = S_S2 + L_S2
S_S3 = S_J2 + L_J
S_END = S_S3 + L_S3
S_VALVE = S_S2 + L_S2 / 2
FLANGE_AT = (T_FLANGE / 2, S_J1 - 0.006, S_S2 + 0.006, S_J2 - 0.006, S_S3 + 0.006, S_END - T_FLANGE / 2)
R_VALVE = 0.019
STEM_TOP = Z_C + 0.070
Z_WHEEL = Z_C + 0.078
R_RIM, T_RIM = 0.044, 0.0075  # rim centre radius and tube radius (15 mm thick: graspable)
R_HUB, R_SPOKE = 0.012, 0.0055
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
    for a in (S_J1, S_J2):
        inside = (s > a) & (s < a + L_J)
        wave = 0.5 * (1 - np.cos(2 * np.pi * (s - a) / BELLOWS_PITCH))
        r = np.where(inside, R_PIPE + BELLOWS_DEPTH * wave, r)
    return r


@functools.lru_cache(maxsize=1)
def _centreline_tree():
    """The model centreline and a KD-tree of its samples at centreline height."""
    from scipy.spatial import cKDTree

    curve = _curve(*POSES[0])
    return curve, cKDTree(np.column_stack([curve.xy, np.full(len(curve.s), Z_C)]))


def _sdf(p: np.ndarray) -> np.ndarray:
    curve, tree = _centreline_tree()
    dist, j = tree.query(p)
    # Beyond the ends the nearest sample is an end point: the blind flanges cap it.
    tube = dist - _tube_radius(curve.s[j])
    pieces = [tube]
    for s_f in FLANGE_AT:
        c = np.interp(s_f, curve.s, curve.xy[:, 0]), np.interp(s_f, curve.s, curve.xy[:, 1])
        th = np.interp(s_f, curve.s, curve.heading)
        t = np.array([np.cos(th), np.sin(th), 0.0]) * T_FLANGE / 2
        ctr = np.array([c[0], c[1], Z_C])
        pieces.append(implicit.rounded_cylinder(p, ctr - t, ctr + t, R_FLANGE, 0.002))
    valve_c = np.array([np.interp(S_VALVE, curve.s, curve.xy[:, 0]), np.interp(S_VALVE, curve.s, curve.xy[:, 1])])
    vz = lambda z: (valve_c[0], valve_c[1], z)  # noqa: E731 - a point on the stem axis
    pieces.append(implicit.sphere(p, vz(Z_C + 0.004), R_VALVE))
    pieces.append(implicit.capsule(p, vz(Z_C), vz(STEM_TOP), 0.0065))
    body = implicit.smooth_union_all(pieces, 0.004)
    wheel = [
        implicit.rounded_cylinder(p, vz(Z_WHEEL - 0.008), vz(Z_WHEEL + 0.007), R_HUB, 0.003),
        implicit.torus_z(p, vz(Z_WHEEL), R_RIM, T_RIM),
    ]
    for k in range(3):
        a = 2 * np.pi * k / 3 + 0.3
        end = (valve_c[0] + R_RIM * np.cos(a), valve_c[1] + R_RIM * np.sin(a), Z_WHEEL)
        wheel.append(implicit.capsule(p, vz(Z_WHEEL), end, R_SPOKE))
    return implicit.smooth_union(body, implicit.smooth_union_all(wheel, 0.004), 0.004)


@functools.lru_cache(maxsize=1)
def _material():
    """Template faces, labels and each vertex's centreline coordinates (s, u, w)."""
    v, f = implicit.mesh_sdf(_sdf, (-0.03, -0.03, -0.002), (0.22, 0.32, Z_WHEEL + 0.01), GRID)
    curve = _curve(*POSES[0])
    # Vertices above the pipes belong to the valve: keep them on the centre module, whose
    # samples are the only candidates, so they move rigidly with it.
    high = v[:, 2] > Z_C + R_FLANGE + 0.002
    s, u = curves.project(curve, v[:, :2])
    s_hi, u_hi = curves.project(curve, v[high, :2], (curve.s > S_S2) & (curve.s < S_J2))
    s[high], u[high] = s_hi, u_hi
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
