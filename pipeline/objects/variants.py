"""Variants of the dataset objects: the same kind of object in other proportions.

A variant ("teddy-b") is its base object's template triangulation with moved vertices,
so it keeps the base's faces, part labels and named parts, and vertex i of any variant
deformation is the same material point as vertex i of the base's model (exact ground
truth across instances as well as across deformations). Deformation 0 is the variant's
own model pose, 1-4 are the base's four poses.

Each variant is a *proportion warp* of the base's rest geometry, written in the
coordinates its generator deforms in, and then posed by the base's own deformation code:

- cable, pipe: a warp of the material coordinates (arclength s, lateral u, height w)
  that `curves.place` bends; a longer part is a stretch of s, a thicker one a scale of
  (u, w) about the centreline. Where a module gets longer, the bends behind it move
  along with the material (the pipe's curvature profile is rebuilt on the new layout).
- teddy: part-local maps of the rest vertices (a limb stretched along its axis beyond
  its label's start, the head scaled about the neck, the belly pushed forward), blended
  by the rig's own joint weights, then posed by the same joints (`teddy.deformed_vertices`
  with `rest=`): rigid parts stay rigid.
- pliers: handles and jaws stretched along their rays beyond the bands where the
  deformation bends or blends (so `_bend` and `_open` move them rigidly), jaws widened
  away from their inner edge (which stays on its ray, so closing still cannot cross).

Every warp is a smooth, orientation-preserving map (monotone along each stretched axis,
positive scale factors), so the rest surface of a variant does not cross itself.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Callable

import numpy as np

from pipeline.objects import cable, curves, pipe, pliers, teddy
from pipeline.objects.common import rest_on_table

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1


@dataclass(frozen=True)
class Variant:
    """name ("teddy-b"), base object name, one-line description, and the function
    k -> (n, 3) float64 vertices of deformation k (on the table, centred)."""

    name: str
    base: str
    description: str
    vertices: Callable[[int], np.ndarray]


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


# --- cable --------------------------------------------------------------------------


def _cable_vertices(k: int, lead: float, plug_len: float, plug_size: float) -> np.ndarray:
    """Cable variant: lead section scaled by `lead` (ramping back to 1 along both strain
    reliefs, whose ends meet the connector and plug), plug body `plug_len` times longer
    (pins shifted, not stretched) and its section `plug_size` times larger."""
    s, u, w, _ = cable._material()
    # Section scale along s: 1 on the connector, `lead` on the cable, back to 1 at the
    # plug's shoulder, `plug_size` on the plug body (a 10 mm ramp at its start).
    knots = [cable.S_CONN, cable.S_CONN + cable.RELIEF_LEN, cable.S_RELIEF, cable.S_SHOULDER - 0.004,
             cable.S_SHOULDER + 0.006]
    f = np.interp(s, knots, [1.0, lead, lead, 1.0, plug_size])
    # Stretch of the plug body only: the pins beyond its face move rigidly.
    s2 = s + (plug_len - 1.0) * (np.clip(s, cable.S_SHOULDER, cable.S_FACE) - cable.S_SHOULDER)
    grid = curves.arclength_grid(float(s2.max()) + curves.CURVE_STEP)
    curve = curves.integrate_curvature(grid, cable._curvature(k, grid))
    return rest_on_table(curves.place(curve, np.maximum(s2, 0.0), f * u, f * w))


# --- pipe ---------------------------------------------------------------------------

#: Plain-pipe bands of the centre module (either side of the valve) and of the outlet
#: module (between its flange and the tee) where a pipe variant inserts length.
_PIPE_BANDS = (
    (pipe.S_S2 + 0.012, pipe.S_VALVE - 0.026),
    (pipe.S_VALVE + 0.026, pipe.S_J2 - 0.012),
    (pipe.S_S3 + 0.014, pipe.S_S3 + 0.044),
)


def _insert_length(s: np.ndarray, extra: tuple[float, ...]) -> np.ndarray:
    """(n,) arclength after stretching each of _PIPE_BANDS by its `extra` metres
    (linearly inside the band, a shift beyond it): monotone in s."""
    out = s.copy()
    for (a, b), d in zip(_PIPE_BANDS, extra):
        out = out + d * np.clip((s - a) / (b - a), 0.0, 1.0)
    return out


@functools.lru_cache(maxsize=1)
def _pipe_valve_group() -> np.ndarray:
    """(n,) bool: valve, stem and wheel above the pipe (they ride with the valve)."""
    _, _, s, u, w = pipe._material()
    return (w > pipe.Z_C + pipe.R_PIPE + 0.003) & (np.hypot(s - pipe.S_VALVE, u) < pipe.R_RIM + pipe.T_RIM + 0.01)


def _pipe_vertices(k: int, wheel: float, extra: tuple[float, float, float]) -> np.ndarray:
    """Pipe variant: the wheel scaled by `wheel` about the stem axis (the stem's top
    ramps into it) and `extra` metres inserted into the centre module (both sides of the
    valve) and the outlet module; the second elbow moves along with the material."""
    _, _, s, u, w = pipe._material()
    group = _pipe_valve_group()
    # Wheel: a horizontal scale about the stem axis, 1 below the stem top, `wheel` from
    # the wheel's label height up (the wheel part is flat, so the scale keeps it level).
    g = 1.0 + (wheel - 1.0) * _smoothstep((w - (pipe.STEM_TOP - 0.012)) / (pipe.WHEEL_LABEL_Z - pipe.STEM_TOP + 0.012))
    g = np.where(group, g, 1.0)
    ds, du = g * (s - pipe.S_VALVE) + pipe.S_VALVE, g * u
    s2 = _insert_length(s, extra)
    # The valve group moves rigidly with the valve's section of the pipe.
    shift = float(_insert_length(np.array([pipe.S_VALVE]), extra)[0] - pipe.S_VALVE)
    s2 = np.where(group, ds + shift, s2)
    u2 = np.where(group, du, u)
    j1, j2 = pipe.POSES[k]
    d2 = sum(extra[:2])  # the second elbow starts this much later
    grid = curves.arclength_grid(pipe.S_END + sum(extra))
    ramp = 0.015
    kappa = curves.turn(grid, pipe.S_J1, pipe.S_S2, np.radians(j1), ramp) + curves.turn(
        grid, pipe.S_J2 + d2, pipe.S_S3 + d2, np.radians(j2), ramp)
    return rest_on_table(curves.place(curves.integrate_curvature(grid, kappa), s2, u2, w))


# --- teddy --------------------------------------------------------------------------


def _limb_stretch(v, a, b, t0: float, factor: float) -> np.ndarray:
    """(n, 3) displacement stretching a limb on axis a->b by `factor` between fraction
    t0 of the axis (its label's start) and its end; beyond the end it shifts rigidly."""
    a, b = np.asarray(a), np.asarray(b)
    t = (v - a) @ (b - a) / ((b - a) @ (b - a))
    return (factor - 1.0) * (np.clip(t, t0, 1.0) - t0)[:, None] * (b - a)


def _head_scale(v: np.ndarray, neck: np.ndarray, factor: float, sc: float) -> np.ndarray:
    """(n, 3) displacement scaling the head by `factor` about the neck: upwards fully,
    sideways only from above the chin (a ramp in height), so the head's lower rim does
    not widen over the shoulders, where a tilted head would then nearly touch them."""
    z = v[:, 2] / sc
    side = 1.0 + (factor - 1.0) * _smoothstep((z - teddy.HEAD_LABEL_Z) / (teddy.HEAD_C[2] - teddy.HEAD_LABEL_Z))
    d = np.zeros_like(v)
    d[:, :2] = (side - 1.0)[:, None] * (v[:, :2] - neck[:2])
    d[:, 2] = (factor - 1.0) * (v[:, 2] - neck[2])
    return d


@functools.lru_cache(maxsize=None)
def _teddy_rest(arm: float, head: float, belly: float, leg: float) -> np.ndarray:
    """(n, 3) float64 rest vertices (the rig's, metres, before table placement) of a
    teddy variant: arms stretched by `arm` and legs by `leg` beyond their labels' start,
    head scaled by `head` about the neck, belly pushed forward by `belly`."""
    v, _, _, weights = teddy._rig()
    sc = teddy.SCALE
    m = teddy._mirror
    d = np.zeros_like(v)
    for name, side in (("right_arm", 1), ("left_arm", -1)):
        a, b = sc * np.array(m(teddy.SHOULDER, side)), sc * np.array(m(teddy.HAND, side))
        d += weights[name][:, None] * _limb_stretch(v, a, b, teddy.ARM_LABEL_T, arm)
    for name, side in (("right_leg", 1), ("left_leg", -1)):
        a, b = sc * np.array(m(teddy.HIP, side)), sc * np.array(m(teddy.FOOT, side))
        d += weights[name][:, None] * _limb_stretch(v, a, b, teddy.LEG_LABEL_T, leg)
    d += weights["head"][:, None] * _head_scale(v, sc * np.array(teddy.NECK), head, sc)
    # Belly: the front of the torso (x < 0, the bear faces -x) pushed forward, most at
    # mid-torso height, nothing near seat, legs, arms and neck (the limbs' own weights
    # damp it where they attach).
    limbs = np.max([weights[n] for n in teddy.PART_NAMES[1:]], axis=0)
    z = v[:, 2] / sc
    bump = np.sin(np.pi * np.clip((z - 0.045) / (0.135 - 0.045), 0.0, 1.0)) ** 2
    d[:, 0] += (belly - 1.0) * (1.0 - limbs) * bump * np.minimum(v[:, 0] - sc * teddy.BODY_C[0], 0.0)
    out = v + d
    out.setflags(write=False)
    return out


def _teddy_vertices(k: int, **proportions) -> np.ndarray:
    return teddy.deformed_vertices(k, rest=_teddy_rest(**proportions))


# --- pliers -------------------------------------------------------------------------

#: Handles stretch beyond their bend band, jaws beyond the roots' blend band: there the
#: opening and the bend move every vertex rigidly, so the stretch commutes with them.
_HANDLE_U0 = pliers.U_BEND + pliers.BEND_WIDTH / 2 + 0.002
_JAW_U0 = pliers.ROOT_BLEND1 + 0.002
_JAW_WIDEN = 0.012  # the jaws' widening ramps in over this length from _JAW_U0


def _arm_warp(v: np.ndarray, mask: np.ndarray, phi: float, side: int, u0: float, stretch: float,
              widen: float) -> np.ndarray:
    """(n, 3): vertices of `mask` stretched along the ray at angle phi beyond u0 and
    their offset v from the ray (into the arm's side) scaled by `widen` (ramped in)."""
    eu, ev = pliers._frame(phi)
    uu, vv = pliers._local(v, phi, side)
    du = (stretch - 1.0) * np.maximum(uu - u0, 0.0)
    dv = (widen - 1.0) * _smoothstep((uu - u0) / _JAW_WIDEN) * vv
    out = v.copy()
    out[mask, :2] += (du[:, None] * eu + side * dv[:, None] * ev)[mask]
    return out


@functools.lru_cache(maxsize=None)
def _pliers_rest(handle: float, jaw: float, jaw_width: float) -> np.ndarray:
    """(n, 3) float64 rest vertices of a pliers variant (template frame)."""
    v, _, labels = pliers._mesh()
    g = pliers.GAMMA0
    out = v.copy()
    out = _arm_warp(out, labels == 1, np.pi - g, -1, _HANDLE_U0, handle, 1.0)
    out = _arm_warp(out, labels == 2, np.pi + g, 1, _HANDLE_U0, handle, 1.0)
    jaws = (v[:, 0] > 0) & (np.hypot(v[:, 0], v[:, 1]) > _JAW_U0)
    out = _arm_warp(out, jaws & (v[:, 1] < 0), -g, -1, _JAW_U0, jaw, jaw_width)  # half A's jaw
    out = _arm_warp(out, jaws & (v[:, 1] > 0), g, 1, _JAW_U0, jaw, jaw_width)  # half B's jaw
    out.setflags(write=False)
    return out


def _pliers_vertices(k: int, **proportions) -> np.ndarray:
    v = _pliers_rest(**proportions)
    gamma, handle, bend = pliers.POSES[k]
    if handle is not None:
        v = pliers._bend(v, handle, bend)
    return rest_on_table(pliers._open(v, np.radians(gamma)))


# --- the catalogue ------------------------------------------------------------------


def _v(name, base, description, fn, **kw) -> Variant:
    return Variant(name, base, description, functools.partial(fn, **kw))


VARIANTS: dict[str, Variant] = {v.name: v for v in (
    _v("cable-b", "cable", "power cord variant: lead 40 % thicker (14 x 10 mm), plug body 25 % longer (58 mm)",
       _cable_vertices, lead=1.4, plug_len=1.25, plug_size=1.0),
    _v("cable-c", "cable", "power cord variant: slim lead (7.5 x 5 mm), plug 20 % wider and taller (43 x 26 mm)",
       _cable_vertices, lead=0.75, plug_len=1.0, plug_size=1.2),
    _v("teddy-b", "teddy", "teddy variant: arms 30 % longer, head 20 % larger (taller and wider above the chin)",
       _teddy_vertices, arm=1.4, head=1.2, belly=1.0, leg=1.0),
    _v("teddy-c", "teddy", "teddy variant: round belly (torso 27 % deeper at mid-height), legs 25 % shorter",
       _teddy_vertices, arm=1.0, head=1.0, belly=1.6, leg=0.6),
    _v("pipe-b", "pipe", "modular pipe variant: hand wheel 30 % larger (134 mm)",
       _pipe_vertices, wheel=1.3, extra=(0.0, 0.0, 0.0)),
    _v("pipe-c", "pipe", "modular pipe variant: centre module 180 mm, outlet 117 mm, wheel 15 % smaller",
       _pipe_vertices, wheel=0.85, extra=(0.015, 0.015, 0.012)),
    _v("pliers-b", "pliers", "pliers variant: handles 29 % longer",
       _pliers_vertices, handle=1.55, jaw=1.0, jaw_width=1.0),
    _v("pliers-c", "pliers", "pliers variant: jaws 20 % longer (85 mm from the pivot) and 30 % wider",
       _pliers_vertices, handle=1.0, jaw=1.4, jaw_width=1.3),
)}
VARIANT_NAMES: tuple[str, ...] = tuple(VARIANTS)


def deformed_vertices(name: str, k: int) -> np.ndarray:
    """(n, 3) float64 vertices of deformation k of variant `name` (a VARIANT_NAMES)."""
    return VARIANTS[name].vertices(k)
