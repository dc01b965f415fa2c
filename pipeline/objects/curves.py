"""Planar centrelines defined by their curvature, and the bending map they induce.

A curve is given by its signed curvature κ(s) on an arclength grid; integrating it gives
the heading θ(s) and the position c(s) in the table plane. Changing κ but not the grid
keeps every arclength: the bend is isometric along the centreline. A material point with
centreline coordinates (s, u, w) (arclength, signed lateral offset to the left of the
tangent, height) sits at c(s) + u·N(s) + w·ẑ, N = ẑ × T. Where κ = 0 on an interval, that
interval moves rigidly, which is how rigid parts (a plug, a valve) ride along.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Bump when an output changes for the same input; it enters cache keys.
VERSION = 1

#: Arclength step of the integration grid (m); placement interpolates linearly in it.
CURVE_STEP = 0.0005


@dataclass(frozen=True)
class PlanarCurve:
    """A planar centreline sampled on a uniform arclength grid.

    s       : (k,) float64, arclength from 0, uniform step
    xy      : (k, 2) float64, positions in the table plane
    heading : (k,) float64, tangent angle in radians
    """

    s: np.ndarray
    xy: np.ndarray
    heading: np.ndarray


def arclength_grid(length: float) -> np.ndarray:
    """(k,) float64: uniform grid 0..length with step close to CURVE_STEP."""
    n = int(np.ceil(length / CURVE_STEP)) + 1
    return np.linspace(0.0, length, n)


def integrate_curvature(s: np.ndarray, kappa: np.ndarray, heading0: float = 0.0) -> PlanarCurve:
    """Curve from curvature samples kappa (k,) on grid s (k,), starting at the origin."""
    ds = np.diff(s)
    theta = heading0 + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
    # Midpoint rule on the heading keeps the step length exactly ds.
    mid = 0.5 * (theta[1:] + theta[:-1])
    steps = np.stack([np.cos(mid), np.sin(mid)], 1) * ds[:, None]
    xy = np.vstack([[0.0, 0.0], np.cumsum(steps, 0)])
    return PlanarCurve(s=s, xy=xy, heading=theta)


def smooth_bump(s: np.ndarray, start: float, end: float, ramp: float) -> np.ndarray:
    """(k,) float64 in [0, 1]: 1 on [start+ramp, end-ramp], cosine ramps to 0 at start/end."""
    up = np.clip((s - start) / ramp, 0.0, 1.0)
    down = np.clip((end - s) / ramp, 0.0, 1.0)
    return 0.25 * (1 - np.cos(np.pi * up)) * (1 - np.cos(np.pi * down))


def turn(s: np.ndarray, start: float, end: float, angle: float, ramp: float) -> np.ndarray:
    """(k,) float64 curvature that turns the heading by `angle` (rad) over [start, end]."""
    w = smooth_bump(s, start, end, ramp)
    return angle * w / np.trapezoid(w, s)


def place(curve: PlanarCurve, s: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(n, 3) float64 positions of material points (s, u, w), each (n,), on `curve`."""
    x = np.interp(s, curve.s, curve.xy[:, 0])
    y = np.interp(s, curve.s, curve.xy[:, 1])
    th = np.interp(s, curve.s, curve.heading)
    return np.stack([x - u * np.sin(th), y + u * np.cos(th), w], 1)


def project(curve: PlanarCurve, xy: np.ndarray, candidates: np.ndarray | None = None):
    """Centreline coordinates (s, u) of points xy (n, 2): the nearest curve sample.

    candidates : optional (k,) bool mask of the curve samples allowed as nearest, to keep
                 a point on the section it belongs to.
    returns s (n,), u (n,) float64
    """
    from scipy.spatial import cKDTree

    idx = np.arange(len(curve.s)) if candidates is None else np.flatnonzero(candidates)
    _, j = cKDTree(curve.xy[idx]).query(xy)
    j = idx[j]
    th = curve.heading[j]
    t = np.stack([np.cos(th), np.sin(th)], 1)
    n = np.stack([-np.sin(th), np.cos(th)], 1)
    d = xy - curve.xy[j]
    # Refine along the tangent so s is continuous, not quantized to the grid.
    s = curve.s[j] + np.einsum("ij,ij->i", d, t)
    return s, np.einsum("ij,ij->i", d, n)
