"""Power cord: a flat-backed cable with a moulded plug at one end and an appliance
connector at the other, lying on the table and bent in its plane.

The template is built straight, in the cable's own frame: x = arclength s from the
connector's end face (s = 0) to the plug's end face (s = S_FACE), y = lateral offset u
(to the left of the direction of increasing s), z = height w above the table. Its
surface is an implicit smooth union (`implicit.py`) of

- the connector (s ≤ S_CONN): an appliance socket lying on its wide side, a trapezoid
  section (wide base, narrow top) with its contact face at s = 0;
- two ribbed strain reliefs where the cable leaves the connector and enters the plug;
- the cable: a D section (flat back on the table, domed top), 10 mm wide and 7 mm tall;
- the plug (s ≥ S_SHOULDER): a flat-based body whose cable entry sits off-centre (the
  body is shifted to the cable's right), a thumb grip on its left flank, and two round
  pins on its end face.

A deformation is only a new curvature profile κ(s) of the planar centreline (`curves.py`):
every vertex keeps its (s, u, w), so arclength is preserved and the cable bends in the
table plane. κ = 0 on the connector, the plug and their strain reliefs, which ride along
rigidly.

Why these shapes (the correspondence depends on them): the intrinsic geometry of a
straight cable is that of a flat cylinder whatever its cross-section, so nothing on the
cable itself says how far round its axis a point lies. Only its two ends can; with a
round plug body and cap (the previous version) a half turn about the axis was a
symmetry of the whole object, and matching put the cable body half a circumference off.
The plug and the connector here have no rotational symmetry about the axis (flat base,
domed or narrow top, an off-centre entry and a side grip on the plug), features of
4–10 mm that survive a 3000-vertex mesh and a depth scan; the flat back keeps the cable
lying flat, so a real one could not twist either. The D section is 10 mm wide: in-plane
bends stretch the outer edge by half the width over the bend radius, so a narrow cable
keeps them closer to isometric.
"""

from __future__ import annotations

import functools

import numpy as np

from pipeline.objects import curves, implicit
from pipeline.objects.common import Template, rest_on_table

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1

NAME = "cable"
DESCRIPTION = (
    "power cord (10 x 7 mm flat-backed) with a 36 x 22 x 46 mm moulded plug at one end, "
    "an appliance connector at the other"
)
PART_NAMES = ("body", "plug")
REGION_PART = "plug"

GRID = 0.0024  # marching-cubes step (m): ≈ the template's edge length
# Cable section: a box with a flat back (small bottom corner radius) and a domed top.
CABLE_HW, CABLE_H = 0.005, 0.007  # half-width and height
CABLE_R_TOP, CABLE_R_BOT = 0.0045, 0.0015
# Connector: s in [0, S_CONN]; trapezoid section, base 26 mm, top 18 mm, 17 mm tall.
S_CONN = 0.036
CONN_HW_BASE, CONN_HW_TOP, CONN_H = 0.013, 0.009, 0.017
CONN_ROUND = 0.0025
# Strain reliefs: round, ribbed, between a connector/plug and the cable.
RELIEF_LEN, RELIEF_R, RIB_DEPTH, N_RIBS = 0.020, 0.0072, 0.0009, 3
S_RELIEF = 0.425  # plug-side relief starts here
S_SHOULDER = S_RELIEF + RELIEF_LEN  # plug body starts; the `plug` part is s >= S_SHOULDER
S_FACE = S_SHOULDER + 0.046  # plug end face
# Plug body: 36 wide, 22 tall, centred 5 mm to the cable's right; rounded 3 mm edges.
PLUG_HW, PLUG_H, PLUG_SHIFT = 0.018, 0.022, -0.005
PLUG_R_TOP, PLUG_R_BOT, PLUG_EDGE = 0.008, 0.003, 0.003
GRIP_W, GRIP_H, GRIP_LEN = 0.006, 0.012, 0.026  # thumb grip on the left flank (u > 0)
PIN_R, PIN_LEN, PIN_SPACING = 0.0028, 0.014, 0.019  # two round pins on the end face
#: The centreline may bend only here; the connector, plug and reliefs stay straight.
S_BEND0, S_BEND1 = S_CONN + RELIEF_LEN + 0.006, S_RELIEF - 0.004

DEFORMATION_DESCRIPTIONS = (
    "gentle S-curve (model)",
    "U-bend, 45 mm radius",
    "Z-fold: two opposite hairpins, 32 mm radius",
    "wave, 2.5 periods",
    "omega loop (hairpin with a balloon)",
)


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _box2(y, z, cy, hy, h, r_top, r_bot):
    """2-D signed distance to the box |y - cy| <= hy, 0 <= z <= h, its top corners
    rounded by r_top and bottom corners by r_bot (exact for r_top = r_bot)."""
    cz = 0.5 * h
    qy, qz = np.abs(y - cy), z - cz
    r = np.where(qz > 0, r_top, r_bot)
    ay = qy - hy + r
    az = np.abs(qz) - cz + r
    return np.hypot(np.maximum(ay, 0), np.maximum(az, 0)) + np.minimum(np.maximum(ay, az), 0) - r


def _relief(x, y, z, x0, x1, r0, r1):
    """Round ribbed strain relief from x0 (radius r0) to x1 (radius r1), resting on the table."""
    t = np.clip((x - x0) / (x1 - x0), 0.0, 1.0)
    env = r0 + (r1 - r0) * _smoothstep(t)
    rib = RIB_DEPTH * 0.5 * (1 - np.cos(2 * np.pi * N_RIBS * t))
    r = env - rib
    d2 = np.hypot(y, z - r) - r
    return np.maximum(d2, np.maximum(x0 - x, x - x1))


def _sdf(p: np.ndarray) -> np.ndarray:
    """Signed distance (approximate) of the straight cord, negative inside. p (n, 3)."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    cable = implicit.extrude(
        _box2(y, z, 0.0, CABLE_HW, CABLE_H, CABLE_R_TOP, CABLE_R_BOT), x, S_CONN - 0.004, S_RELIEF + 0.004, 0.0
    )
    # Connector: the half width shrinks linearly with height (trapezoid), flat base.
    hw = CONN_HW_BASE + (CONN_HW_TOP - CONN_HW_BASE) * np.clip(z / CONN_H, 0, 1)
    conn2 = _box2(y, z, 0.0, hw, CONN_H, CONN_ROUND, CONN_ROUND) * 0.95  # slanted sides: shrink the estimate
    conn = implicit.extrude(conn2, x, 0.0, S_CONN, CONN_ROUND)
    relief_c = _relief(x, y, z, S_CONN - 0.002, S_CONN + RELIEF_LEN, 0.0075, 0.0050)
    relief_p = _relief(x, y, z, S_RELIEF, S_SHOULDER + 0.002, 0.0050, RELIEF_R)
    plug2 = _box2(y, z, PLUG_SHIFT, PLUG_HW, PLUG_H, PLUG_R_TOP, PLUG_R_BOT)
    grip_c = S_SHOULDER + 0.45 * (S_FACE - S_SHOULDER)
    grip2 = _box2(y, z, PLUG_SHIFT + PLUG_HW, GRIP_W, GRIP_H, 0.004, 0.003)
    grip = np.maximum(grip2, np.abs(x - grip_c) - 0.5 * GRIP_LEN)
    plug = implicit.smooth_union(implicit.extrude(plug2, x, S_SHOULDER, S_FACE, PLUG_EDGE), grip, 0.004)
    pins = []
    for side in (-1, 1):
        a = (S_FACE - 0.002, PLUG_SHIFT + side * PIN_SPACING / 2, 0.5 * PLUG_H)
        b = (S_FACE + PIN_LEN - PIN_R, a[1], a[2])
        pins.append(implicit.capsule(p, a, b, PIN_R))
    plug = implicit.smooth_union_all([plug, *pins], 0.0015)
    d = implicit.smooth_union_all([cable, relief_c, relief_p], 0.002)
    d = implicit.smooth_union(d, conn, 0.003)
    d = implicit.smooth_union(d, plug, 0.004)
    # Flat on the table: the fillets of the unions would bulge below z = 0; cut them.
    return np.maximum(d, -z)


@functools.lru_cache(maxsize=1)
def _material() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Centreline coordinates (s, u, w), each (n,) float64, of the template vertices,
    and the faces (m, 3) int64: the straight cord's mesh, read in its own frame."""
    lo = (-0.001, PLUG_SHIFT - PLUG_HW - 0.002, -0.001)
    hi = (S_FACE + PIN_LEN + 0.001, PLUG_SHIFT + PLUG_HW + 2 * GRIP_W + 0.002, PLUG_H + 0.001)
    v, f = implicit.mesh_sdf(_sdf, lo, hi, GRID)
    s, u, w = (np.ascontiguousarray(v[:, i]) for i in range(3))
    for a in (s, u, w, f):
        a.setflags(write=False)
    return s, u, w, f


def _curvature(k: int, s: np.ndarray) -> np.ndarray:
    """(len(s),) float64 centreline curvature of deformation k on arclength grid s."""
    L = S_BEND1 - S_BEND0
    u = np.clip((s - S_BEND0) / L, 0.0, 1.0)
    inside = (s > S_BEND0) & (s < S_BEND1)
    if k == 0:  # S: heading θ = A·sin(2πu) on the bendable zone
        return inside * 1.0 * 2 * np.pi / L * np.cos(2 * np.pi * u) * curves.smooth_bump(s, S_BEND0, S_BEND1, 0.03)
    if k == 1:  # U: a half turn in the middle
        mid = S_BEND0 + 0.5 * L
        return curves.turn(s, mid - 0.075, mid + 0.075, np.pi, 0.03)
    if k == 2:  # Z-fold: a left hairpin then a right hairpin, 32 mm radius, legs parallel
        r, ramp = 0.032, 0.02
        a = S_BEND0 + 0.22 * L
        b = S_BEND1 - 0.22 * L - np.pi * r
        return curves.turn(s, a, a + np.pi * r, np.pi, ramp) + curves.turn(s, b, b + np.pi * r, -np.pi, ramp)
    if k == 3:  # wave: 2.5 periods of θ = A·sin
        return inside * 0.85 * 5 * np.pi / L * np.cos(5 * np.pi * u) * curves.smooth_bump(s, S_BEND0, S_BEND1, 0.02)
    if k == 4:  # omega: short right turn, a 240° left loop, short right turn; net half turn
        leg, alpha = 0.025, np.radians(30)
        a, b = S_BEND0 + 0.015 + leg, S_BEND1 - 0.015 - leg
        return (
            curves.turn(s, a - leg, a, -alpha, 0.012)
            + curves.turn(s, a, b, np.pi + 2 * alpha, 0.03)
            + curves.turn(s, b, b + leg, -alpha, 0.012)
        )
    raise ValueError(k)


def template() -> Template:
    """The cord's template triangulation in the model pose, with part labels."""
    s, _, _, faces = _material()
    verts = deformed_vertices(0)
    labels = np.where(s >= S_SHOULDER, 1, 0).astype(np.int16)
    return Template(verts, faces, labels, PART_NAMES)


def deformed_vertices(k: int) -> np.ndarray:
    """(n, 3) float64 vertices of deformation k, resting on the table, centred."""
    s, u, w, _ = _material()
    grid = curves.arclength_grid(float(s.max()) + curves.CURVE_STEP)
    curve = curves.integrate_curvature(grid, _curvature(k, grid))
    # The connector's face lies at s ≈ 0; a vertex a hair below 0 extends the straight start.
    return rest_on_table(curves.place(curve, np.maximum(s, 0.0), u, w))
