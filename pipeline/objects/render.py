"""Part colours and the headless 4 × 5 overview picture of the dataset."""

from __future__ import annotations

import logging
import textwrap
from pathlib import Path

import numpy as np

from pipeline.geometry import face_normals

log = logging.getLogger(__name__)

#: Bump when the picture changes for the same dataset.
VERSION = 1

#: RGB per part name; "body" is a neutral grey so named parts stand out.
PART_COLORS: dict[str, tuple[int, int, int]] = {
    "body": (178, 178, 172),
    "plug": (214, 69, 65),
    "head": (230, 159, 0),
    "right_arm": (213, 54, 60),
    "left_arm": (0, 114, 178),
    "right_leg": (204, 121, 167),
    "left_leg": (86, 180, 233),
    "wheel": (214, 69, 65),
    "left_handle": (213, 54, 60),
    "right_handle": (0, 114, 178),
}
#: Colours for part names not in PART_COLORS, by position (deterministic).
_FALLBACK = ((0, 158, 115), (240, 228, 66), (153, 102, 204), (120, 94, 240), (255, 127, 14))

#: Camera per object (elevation, azimuth in degrees) that shows its parts best.
_VIEWS = {"cable": (58, -70), "teddy": (18, 205), "pipe": (32, -55), "pliers": (62, -100)}
_LIGHT = np.array([-0.35, -0.45, 0.82])


def part_colors(part_names) -> np.ndarray:
    """(len(part_names), 3) uint8 RGB colours: the fixed colour of each known part name,
    a fallback palette colour for others."""
    out = np.empty((len(part_names), 3), dtype=np.uint8)
    for i, name in enumerate(part_names):
        out[i] = PART_COLORS.get(name, _FALLBACK[i % len(_FALLBACK)])
    return out


def _shaded_face_colors(vertices: np.ndarray, faces: np.ndarray, face_rgb: np.ndarray) -> np.ndarray:
    """(m, 3) float RGB in [0, 1]: part colour × (ambient + Lambert) light."""
    n = face_normals(vertices, faces)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    light = _LIGHT / np.linalg.norm(_LIGHT)
    lam = np.clip(n @ light, 0.0, 1.0)
    return np.clip(face_rgb / 255.0 * (0.38 + 0.68 * lam)[:, None], 0.0, 1.0)


def render_grid(path, *, names=None, size_px: tuple[int, int] | None = None) -> None:
    """Write a PNG of objects (rows) × deformations (columns), parts coloured.

    names : the rows, dataset objects or variants (None: the four dataset objects)
    Headless (matplotlib Agg). size_px is (width, height) of the image in pixels
    (None: 2000 wide, 400 per row).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from pipeline.objects import N_DEFORMATIONS, OBJECT_NAMES, base_object, load_object, object_info

    names = OBJECT_NAMES if names is None else tuple(names)
    dpi = 100
    width, height = size_px or (2000, 400 * len(names))
    fig = plt.figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="white")
    rows, cols = len(names), N_DEFORMATIONS
    title_size = max(5.0, 0.0058 * width)
    for r, name in enumerate(names):
        info = object_info(name)
        for c in range(cols):
            inst = load_object(name, c)
            v, f = inst.mesh.vertices, inst.mesh.faces
            # A face takes the highest label among its corners, so part borders are crisp.
            face_rgb = part_colors(inst.part_names)[inst.labels[f].max(1)].astype(np.float64)
            # Leave the top 18 % of each cell for the two-line title.
            ax = fig.add_axes(
                [c / cols, 1 - (r + 1) / rows, 1 / cols, 0.82 / rows], projection="3d", computed_zorder=False
            )
            poly = Poly3DCollection(v[f], facecolors=_shaded_face_colors(v, f, face_rgb), edgecolors="none")
            ax.add_collection3d(poly)
            lo, hi = v.min(0), v.max(0)
            mid, half = (lo + hi) / 2, (hi - lo).max() / 2 * 0.78
            ax.set_xlim(mid[0] - half, mid[0] + half)
            ax.set_ylim(mid[1] - half, mid[1] + half)
            ax.set_zlim(mid[2] - half, mid[2] + half)
            ax.set_box_aspect((1, 1, 1))
            ax.view_init(*_VIEWS[base_object(name)])
            ax.set_axis_off()
            label = "model" if c == 0 else f"deformation {c}"
            desc = textwrap.shorten(info.deformation_descriptions[c], width=44, placeholder="…")
            ax.set_title(f"{name} · {label}\n{desc}", fontsize=title_size, pad=0)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, facecolor="white")
    plt.close(fig)
    log.info("rendered %d x %d object grid to %s", rows, cols, path)
