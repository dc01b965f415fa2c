"""Power cable with a plug: one generalized-cylinder sweep, bent along its centreline.

The template is a ring grid swept along arclength s from a plain rounded cap (s = 0) to
the plug's flat end face (s = S_FACE). Each ring is a superellipse whose half-width a
(across, in the table plane), half-height b and exponent p change with s: round tube →
ribbed strain relief → rounded-box plug body. Ring centres sit at height b so the cable
lies on the table along its whole length. A deformation is only a new curvature profile
κ(s) of the planar centreline (isometric bending, `curves.py`); κ = 0 from the strain
relief on, so the plug is rigid.
"""

from __future__ import annotations

import functools

import numpy as np

from pipeline.objects import curves
from pipeline.objects.common import Template, orient_outward, rest_on_table

NAME = "cable"
DESCRIPTION = "power cable (12 mm round) with a 30 x 20 x 50 mm plug at one end, rounded cap at the other"
PART_NAMES = ("body", "plug")
REGION_PART = "plug"

#: Vertices around every ring; sets the tube's edge length (2π·6 mm / 16 ≈ 2.4 mm).
N_THETA = 16
R_TUBE = 0.006  # tube radius: a 12 mm cable
R_RELIEF = 0.0078  # strain relief envelope radius at the plug
RIB_DEPTH = 0.0008
N_RIBS = 3
S_RELIEF = 0.400  # arclength where the strain relief starts
S_SHOULDER = S_RELIEF + 0.024  # relief → plug body transition
S_BODY = S_SHOULDER + 0.010
S_FACE = S_BODY + 0.040  # plug end face
PLUG_A, PLUG_B, PLUG_P = 0.015, 0.010, 4.0  # plug half-width, half-height, superellipse exponent
PLUG_WAIST = 0.06  # relative waist of the plug body, for the grip
FACE_ROUND = 0.003  # radius of the rounded edge around the end face
#: The plug part: the rigid body from the shoulder on (not the strain relief).
S_PLUG = S_SHOULDER
#: The centreline may bend only here; straight lead-ins keep both ends clean.
S_BEND0, S_BEND1 = 0.012, S_RELIEF - 0.004

DEFORMATION_DESCRIPTIONS = (
    "gentle S-curve (model)",
    "U-bend, 45 mm radius",
    "planar spiral coil, 1.5 turns, 26 mm pitch",
    "wave, 2.5 periods",
    "omega loop (hairpin with a balloon)",
)


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _section(s: float) -> tuple[float, float, float, float]:
    """(a, b, p, h) of the ring at arclength s on the swept part (excluding the end caps)."""
    if s < S_RELIEF:
        return R_TUBE, R_TUBE, 2.0, R_TUBE
    if s < S_SHOULDER:
        u = (s - S_RELIEF) / (S_SHOULDER - S_RELIEF)
        env = R_TUBE + (R_RELIEF - R_TUBE) * _smoothstep(u / 0.3)
        # Ribs only after the envelope has grown, so they do not notch the tube.
        rib = RIB_DEPTH * 0.5 * (1 - np.cos(2 * np.pi * N_RIBS * u)) * (u > 0.3 / N_RIBS)
        return env - rib, env - rib, 2.0, env
    if s < S_BODY:
        t = _smoothstep((s - S_SHOULDER) / (S_BODY - S_SHOULDER))
        b = R_RELIEF + (PLUG_B - R_RELIEF) * t
        return R_RELIEF + (PLUG_A - R_RELIEF) * t, b, 2.0 + (PLUG_P - 2.0) * t, b
    u = (s - S_BODY) / (S_FACE - S_BODY)
    waist = 1 - PLUG_WAIST * np.sin(np.pi * u)
    return PLUG_A * waist, PLUG_B, PLUG_P, PLUG_B


def _ring(a: float, b: float, p: float) -> np.ndarray:
    """(N_THETA, 2) float64 superellipse points (x across, y up), ring vertex 0 at the bottom."""
    t = -np.pi / 2 + 2 * np.pi * np.arange(N_THETA) / N_THETA
    c, s = np.cos(t), np.sin(t)
    e = 2.0 / p
    return np.stack([a * np.sign(c) * np.abs(c) ** e, b * np.sign(s) * np.abs(s) ** e], 1)


def _perimeter(a: float, b: float, p: float) -> float:
    r = _ring(a, b, p)
    return float(np.linalg.norm(r - np.roll(r, 1, 0), axis=1).sum())


def _stations() -> list[tuple[float, float, float, float, float]]:
    """Ring stations (s, a, b, p, h) from the cap at s = 0 to the centre of the end face."""
    rows = []
    n_cap = 4  # hemispherical cap: quarter arc of R_TUBE in 4 rings (≈ 2.4 mm steps)
    for k in range(1, n_cap + 1):
        phi = 0.5 * np.pi * k / n_cap
        r = R_TUBE * np.sin(phi)
        rows.append((R_TUBE * (1 - np.cos(phi)), r, r, 2.0, R_TUBE))
    # Ring spacing ≈ the ring's edge length (near-square quads): place rings at integer
    # values of N(s) = ∫ ds / step(s), rescaled so the last one lands on s_end exactly.
    s_end = S_FACE - FACE_ROUND
    rib_period = (S_SHOULDER - S_RELIEF) / N_RIBS
    fine = np.linspace(R_TUBE, s_end, 4000)
    step = np.array([_perimeter(*_section(x)[:3]) / N_THETA for x in fine])
    step = np.where((fine > S_RELIEF - 0.002) & (fine < S_SHOULDER), np.minimum(step, rib_period / 4), step)
    count = np.concatenate([[0.0], np.cumsum(np.diff(fine) / (0.5 * (step[1:] + step[:-1])))])
    n_rings = max(int(round(count[-1])), 1)
    for x in np.interp(np.arange(1, n_rings + 1) * count[-1] / n_rings, count, fine):
        rows.append((float(x), *_section(float(x))))
    a0, b0, p0, h0 = _section(s_end)
    n_edge = 2
    for k in range(1, n_edge + 1):
        phi = 0.5 * np.pi * k / n_edge
        d = FACE_ROUND * (1 - np.cos(phi))
        rows.append((s_end + FACE_ROUND * np.sin(phi), a0 - d, b0 - d, p0, h0))
    # Flat face: two shrinking rings, then the pole; these scales give the roundest fan.
    for lam in (0.7, 0.4):
        # Inner face rings round off towards the pole (p → 2) so the fan has no slivers.
        p_k = 2.0 + (p0 - 2.0) * lam
        rows.append((S_FACE, (a0 - FACE_ROUND) * lam, (b0 - FACE_ROUND) * lam, p_k, h0))
    return rows


def _grid_faces(n_rings: int) -> np.ndarray:
    """(m, 3) int64 faces of a ring grid with a pole vertex at each end.

    Vertex 0 is the start pole, ring k occupies 1 + k·N_THETA .. , the last vertex is the
    end pole. Quads are split along alternating diagonals (no directional bias).
    """
    n = N_THETA
    faces = []
    j = np.arange(n)
    jn = (j + 1) % n
    faces.append(np.stack([np.zeros(n, np.int64), 1 + jn, 1 + j], 1))
    for k in range(n_rings - 1):
        a, b = 1 + k * n + j, 1 + k * n + jn
        c, d = 1 + (k + 1) * n + jn, 1 + (k + 1) * n + j
        alt = ((j + k) % 2).astype(bool)
        t1 = np.where(alt[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
        t2 = np.where(alt[:, None], np.stack([a, c, d], 1), np.stack([b, c, d], 1))
        faces += [t1, t2]
    pole = 1 + n_rings * n
    last = 1 + (n_rings - 1) * n
    faces.append(np.stack([np.full(n, pole), last + j, last + jn], 1))
    return np.vstack(faces).astype(np.int64)


@functools.lru_cache(maxsize=1)
def _material() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Centreline coordinates of every template vertex and the faces.

    returns s, u, w (n,) float64 (arclength, offset across, height) and faces (m, 3)
    """
    st = np.array(_stations())
    rings = [_ring(a, b, p) for _, a, b, p, _ in st]
    s = np.concatenate([[0.0], np.repeat(st[:, 0], N_THETA), [S_FACE]])
    xy = np.vstack([[[0.0, 0.0]], *rings, [[0.0, 0.0]]])
    h = np.concatenate([[R_TUBE], np.repeat(st[:, 4], N_THETA), [st[-1, 4]]])
    faces = _grid_faces(len(st))
    for arr in (s, xy, h, faces):
        arr.setflags(write=False)
    return s, xy[:, 0], h + xy[:, 1], faces


def _curvature(k: int, s: np.ndarray) -> np.ndarray:
    """(len(s),) float64 centreline curvature of deformation k on arclength grid s."""
    L = S_BEND1 - S_BEND0
    u = np.clip((s - S_BEND0) / L, 0.0, 1.0)
    inside = (s > S_BEND0) & (s < S_BEND1)
    if k == 0:  # S: heading θ = A·sin(2πu) on the bendable zone
        return inside * 1.0 * 2 * np.pi / L * np.cos(2 * np.pi * u) * curves.smooth_bump(s, S_BEND0, S_BEND1, 0.03)
    if k == 1:  # U: a half turn in the middle
        mid = S_BEND0 + 0.5 * L
        return curves.turn(s, mid - 0.085, mid + 0.085, np.pi, 0.03)
    if k == 2:  # spiral from the capped end outwards: κ = 1/r, r² = r0² + 2·pitch/(2π)·σ
        r0, pitch = 0.022, 0.026
        sigma = np.clip(s - S_BEND0, 0.0, None)
        kap = 1.0 / np.sqrt(r0**2 + 2 * pitch / (2 * np.pi) * sigma)
        return kap * curves.smooth_bump(s, S_BEND0, S_BEND1 - 0.03, 0.012)
    if k == 3:  # wave: 2.5 periods of θ = A·sin
        return inside * 0.6 * 5 * np.pi / L * np.cos(5 * np.pi * u) * curves.smooth_bump(s, S_BEND0, S_BEND1, 0.02)
    if k == 4:  # omega: short right turn, a 240° left loop, short right turn; net half turn
        leg, alpha = 0.03, np.radians(30)
        a, b = S_BEND0 + 0.02 + leg, S_BEND1 - 0.02 - leg
        return (
            curves.turn(s, a - leg, a, -alpha, 0.015)
            + curves.turn(s, a, b, np.pi + 2 * alpha, 0.03)
            + curves.turn(s, b, b + leg, -alpha, 0.015)
        )
    raise ValueError(k)


def template() -> Template:
    """The cable's template triangulation in the model pose, with part labels."""
    s, _, _, faces = _material()
    verts = deformed_vertices(0)
    labels = np.where(s >= S_PLUG, 1, 0).astype(np.int16)
    return Template(verts, orient_outward(verts, faces), labels, PART_NAMES)


def deformed_vertices(k: int) -> np.ndarray:
    """(n, 3) float64 vertices of deformation k, resting on the table, centred."""
    s, u, w, _ = _material()
    grid = curves.arclength_grid(S_FACE)
    curve = curves.integrate_curvature(grid, _curvature(k, grid))
    return rest_on_table(curves.place(curve, s, u, w))
