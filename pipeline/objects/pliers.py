"""Pliers lying flat: two halves crossing at a pivot, opened, closed and bent.

Object frame (template): the pivot axis is vertical through the origin, the jaws point to
+x and the handles to −x. Seen from above with the jaws pointing away from you, the
`left_handle` is on the left, at y > 0, and the `right_handle` at y < 0. Half A is the
left handle with the jaw at y < 0 (the halves cross); half B the right handle with the
jaw at y > 0. The left handle is curved with five grip ridges on its outer edge, the
right handle is straight and plain, and a single rivet head sits on top of the pivot, so
no rotation maps one handle onto the other. Half B's jaw has a wire-cutter notch (a
7.6 mm half disk) in its inner edge and half A's has none: without it the two jaws were
mirror images, and at a wide opening, where the pivot region stretches, matching swapped
them.

Every jaw and handle has its inner edge on a ray from the pivot, at polar angle ±γ (jaws)
and 180° ∓ γ (handles), γ being half the opening. Opening or closing by Δ rotates half A
by −Δ and half B by +Δ about z. The pivot disk keeps its angle (the mean of the two
halves), both halves' roots blend in radius from the disk's rim to 33 mm, and the angular
gaps between arms blend in angle. Splitting the relative rotation between both roots,
over a 22 mm band, keeps the pivot region close to isometric: the largest principal
stretch of any triangle is below 35 % at 80° (it was 110 % when the disk turned with
half A and only half B's roots, over 16 mm, took the whole relative rotation). The map
keeps every point's distance from the pivot and is monotone in angle wherever there is
material, so opening never makes the surface cross itself.
"""

from __future__ import annotations

import functools

import numpy as np

from pipeline.objects import implicit
from pipeline.objects.common import Template, rest_on_table

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1

NAME = "pliers"
DESCRIPTION = (
    "combination pliers, 20 cm; curved ridged left handle, straight right handle, one rivet head, "
    "wire-cutter notch in one jaw"
)
PART_NAMES = ("body", "left_handle", "right_handle")
REGION_PART = "left_handle"
#: kg/m^3: solid steel. The protocol's 300 kg/m^3 would make these pliers weigh 18 g,
#: where a real pair weighs hundreds; so light a body jitters out of a 50 N pinch in
#: PyBullet (the same grasps dropped during the rotation at 300 and held at 2000 and 7850).
DENSITY = 7850.0

GRID = 0.0026  # marching-cubes step (m)
GAMMA0 = np.radians(20.0)  # half opening of the template (deformation 0)
R_PIVOT = 0.013  # pivot disk radius
T_STEEL, T_GRIP = 0.009, 0.012  # thickness of jaws/pivot and of the handle grips
EDGE_ROUND = 0.003
FILLET = 0.004
RIVET_R = 0.006
ROOT_U = 0.010  # arms start inside the pivot disk at this distance from the pivot
R_LABEL = 0.040  # handles are labelled beyond this distance from the pivot
#: Angular half-width of the blend in each gap between arms (< GAMMA0: arms stay rigid).
GAP_BLEND = 0.85 * GAMMA0
#: Radial blend of both halves' roots, from just inside the disk rim outwards.
ROOT_BLEND0, ROOT_BLEND1 = R_PIVOT - 0.002, R_PIVOT + 0.020
#: Wire-cutter notch in half B's jaw: a half disk cut into its inner edge at NOTCH_U.
NOTCH_U, NOTCH_R = 0.030, 0.0038
U_BEND = 0.072  # handle bend: centre of the bend along the handle (from the pivot)
BEND_WIDTH = 0.022

#: Per deformation: (half opening γ in degrees, handle to bend or None, bend degrees;
#: a positive bend turns the handle outwards, away from the other one).
POSES = (
    (20.0, None, 0.0),
    (40.0, None, 0.0),
    (34.0, "right_handle", 25.0),
    (6.0, "left_handle", -8.0),
    (2.3, None, 0.0),
)
DEFORMATION_DESCRIPTIONS = (
    "half open, 40° between the handles (model)",
    "wide open, 80°",
    "open 68°, right handle bent outwards by 25°",
    "nearly closed (12°), left handle bent inwards by 8°",
    "closed: jaws and handles nearly touching",
)


def _frame(phi: float):
    return np.array([np.cos(phi), np.sin(phi)]), np.array([-np.sin(phi), np.cos(phi)])


def _local(p: np.ndarray, phi: float, side: int):
    """Coordinates (u along the ray at angle phi, v into the arm's side) of points p."""
    eu, ev = _frame(phi)
    return p[:, :2] @ eu, side * (p[:, :2] @ ev)


def _chain2d(u, v, nodes) -> np.ndarray:
    """2D distance to a chain of tapered capsules through nodes [(u, v_axis, radius)]."""
    q = np.column_stack([u, v, np.zeros_like(u)])
    d = np.full(len(u), np.inf)
    for (u0, v0, r0), (u1, v1, r1) in zip(nodes[:-1], nodes[1:]):
        d = np.minimum(d, implicit.capsule(q, (u0, v0, 0), (u1, v1, 0), r0, r1))
    return d


def _left_handle_nodes():
    """Axis nodes (u, v, radius) of the curved left handle: radial root, outward bow."""
    out = []
    for u in np.linspace(ROOT_U, 0.128, 14):
        r = 0.0065 + 0.002 * np.clip((u - 0.032) / 0.02, 0, 1)
        bow = 0.011 * np.sin(np.pi * np.clip((u - 0.032) / 0.096, 0, 1)) ** 2
        out.append((u, r + bow, r))
    return out


def _sdf(p: np.ndarray) -> np.ndarray:
    z = p[:, 2]
    pieces = []
    # Jaws: tapered, inner edge on the ray, A below the axis (y < 0), B above.
    jaw = [(ROOT_U, 0.0075, 0.0075), (0.045, 0.0055, 0.0055), (0.068, 0.003, 0.003)]
    for phi, side in ((-GAMMA0, -1), (GAMMA0, 1)):
        u, v = _local(p, phi, side)
        d2 = _chain2d(u, v, jaw)
        if side == 1:  # half B's jaw: a wire-cutter notch in its inner edge
            d2 = implicit.smooth_subtract(d2, np.hypot(u - NOTCH_U, v) - NOTCH_R, 0.0012)
        pieces.append(implicit.extrude(d2, z, 0, T_STEEL, EDGE_ROUND))
    # Left handle (half A): curved, with ridges on its outer edge.
    nodes = _left_handle_nodes()
    u, v = _local(p, np.pi - GAMMA0, -1)
    d2 = _chain2d(u, v, nodes)
    q = np.column_stack([u, v, np.zeros_like(u)])
    for uk in 0.062 + 0.012 * np.arange(5):
        vk = np.interp(uk, [n[0] for n in nodes], [n[1] + n[2] for n in nodes])
        d2 = implicit.smooth_union(d2, implicit.sphere(q, (uk, vk - 0.0008, 0), 0.0026), 0.0015)
    pieces.append(implicit.extrude(d2, z, 0, T_GRIP, EDGE_ROUND + 0.001))
    # Right handle (half B): straight.
    straight = [(ROOT_U, 0.0065, 0.0065), (0.052, 0.0082, 0.0082), (0.128, 0.0082, 0.0082)]
    d2 = _chain2d(*_local(p, np.pi + GAMMA0, 1), straight)
    pieces.append(implicit.extrude(d2, z, 0, T_GRIP, EDGE_ROUND + 0.001))
    disk = implicit.extrude(np.hypot(p[:, 0], p[:, 1]) - R_PIVOT, z, 0, T_STEEL, EDGE_ROUND)
    body = implicit.smooth_union_all([disk, *pieces], FILLET)
    rivet = implicit.sphere(p, (0.0, 0.0, T_STEEL - 0.0035), RIVET_R)  # one head, on top
    return implicit.smooth_union(body, rivet, 0.0015)


def _b_weight(phi: np.ndarray) -> np.ndarray:
    """(n,) in [0, 1]: 1 in half B's sectors (quadrants I and III), 0 in A's, blended
    across the four gaps between arms (sin 2φ changes sign in each gap)."""
    s0 = np.sin(2 * GAP_BLEND)
    t = np.clip(0.5 + 0.5 * np.sin(2 * phi) / s0, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _smoothstep(x):
    t = np.clip(x, 0.0, 1.0)
    return t * t * (3 - 2 * t)


@functools.lru_cache(maxsize=1)
def _mesh():
    v, f = implicit.mesh_sdf(_sdf, (-0.15, -0.1, -0.005), (0.08, 0.1, 0.02), GRID)
    r = np.hypot(v[:, 0], v[:, 1])
    labels = np.zeros(len(v), dtype=np.int16)
    handle = (r > R_LABEL) & (v[:, 0] < 0)
    labels[handle & (v[:, 1] > 0)] = 1
    labels[handle & (v[:, 1] < 0)] = 2
    for a in (v, f, labels):
        a.setflags(write=False)
    return v, f, labels


def _bend(v: np.ndarray, handle: str, degrees: float) -> np.ndarray:
    """Bend one handle in the table plane about a vertical axis at U_BEND along it."""
    if handle == "left_handle":
        phi_in, side, sign = np.pi - GAMMA0, -1, -1.0  # outwards = clockwise for the left
    else:
        phi_in, side, sign = np.pi + GAMMA0, 1, 1.0
    eu, ev = _frame(phi_in)
    u = v[:, :2] @ eu
    mine = (v[:, 0] < 0) & ((v[:, 1] > 0) if handle == "left_handle" else (v[:, 1] < 0))
    w = _smoothstep((u - (U_BEND - BEND_WIDTH / 2)) / BEND_WIDTH) * mine
    center = U_BEND * eu + side * 0.008 * ev
    th = sign * np.radians(degrees) * w
    d = v[:, :2] - center
    c, s = np.cos(th), np.sin(th)
    out = v.copy()
    out[:, 0] = center[0] + c * d[:, 0] - s * d[:, 1]
    out[:, 1] = center[1] + s * d[:, 0] + c * d[:, 1]
    return out


def _open(v: np.ndarray, gamma: float) -> np.ndarray:
    """Rotate half A by −Δ and half B by +Δ (Δ = gamma − GAMMA0) about the pivot; the
    pivot disk stays, each half's roots blend from 0 to ±Δ across the root band.

    Angles and radii are taken in the template, so this composes after `_bend` only
    because the bend stays inside the handle's own sector.
    """
    delta = gamma - GAMMA0
    phi = np.arctan2(v[:, 1], v[:, 0])
    r = np.hypot(v[:, 0], v[:, 1])
    beta = _smoothstep((r - ROOT_BLEND0) / (ROOT_BLEND1 - ROOT_BLEND0))
    theta = beta * delta * (2 * _b_weight(phi) - 1)
    c, s = np.cos(theta), np.sin(theta)
    out = v.copy()
    out[:, 0] = c * v[:, 0] - s * v[:, 1]
    out[:, 1] = s * v[:, 0] + c * v[:, 1]
    return out


def template() -> Template:
    _, f, labels = _mesh()
    return Template(deformed_vertices(0), f, labels, PART_NAMES)


def deformed_vertices(k: int) -> np.ndarray:
    v, _, _ = _mesh()
    gamma, handle, bend = POSES[k]
    if handle is not None:
        v = _bend(v, handle, bend)
    return rest_on_table(_open(v, np.radians(gamma)))
