"""The simulated depth camera: render with TinyRenderer, back-project to 3-D points.

Camera frame = OpenCV (x right, y down, z forward); K is the OpenCV pinhole matrix with
pixel centres at integer coordinates. PyBullet wants OpenGL matrices; the conversion
lives here and nowhere else.
"""

from __future__ import annotations

import numpy as np

from pipeline.sim import constants as C
from pipeline.sim.transforms import invert

VERSION = 1

# OpenCV camera axes expressed in OpenGL camera axes (y up, z backwards)
_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])


def view_matrix(base_from_camera: np.ndarray) -> list[float]:
    """PyBullet view matrix (16 floats, column-major) of an OpenCV camera pose."""
    gl_from_base = _GL_FROM_CV @ invert(base_from_camera)
    return gl_from_base.T.reshape(-1).tolist()


def projection_matrix(K: np.ndarray, width: int, height: int,
                      near: float = C.CAMERA_NEAR, far: float = C.CAMERA_FAR) -> list[float]:
    """PyBullet (OpenGL) projection matrix (16 floats, column-major) for intrinsics K.

    Built so that TinyRenderer's image obeys K exactly: TinyRenderer samples each pixel
    at its corner rather than its centre (measured: with the textbook OpenGL matrix the
    image behaves as if the principal point were (cx + 1/2, cy - 1/2)), so the matrix
    shifts the principal point by the opposite half pixel. tests/test_scan.py checks
    the back-projection of a box to well under a millimetre.
    """
    fx, fy = K[0, 0], K[1, 1]
    # textbook: cx + 0.5, cy + 0.5 (pixel-edge convention); minus TinyRenderer's offset
    cx, cy = K[0, 2], K[1, 2] + 1.0
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * fx / width
    P[0, 2] = 1.0 - 2.0 * cx / width
    P[1, 1] = 2.0 * fy / height
    P[1, 2] = 2.0 * cy / height - 1.0
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = -1.0
    return P.T.reshape(-1).tolist()


def render(client: int, base_from_camera: np.ndarray, K: np.ndarray, width: int, height: int,
           near: float = C.CAMERA_NEAR, far: float = C.CAMERA_FAR) -> tuple[np.ndarray, np.ndarray]:
    """Render a noise-free depth image and the segmentation with TinyRenderer.

    Returns
    -------
    depth        : (height, width) float32, z along the optical axis in metres; 0 where
                   the ray hits nothing within the far plane
    segmentation : (height, width) int32, PyBullet body unique id per pixel, -1 none
    """
    import pybullet as pb

    _, _, _, depth_buffer, seg = pb.getCameraImage(
        width,
        height,
        viewMatrix=view_matrix(base_from_camera),
        projectionMatrix=projection_matrix(K, width, height, near, far),
        renderer=pb.ER_TINY_RENDERER,
        physicsClientId=client,
    )
    d = np.asarray(depth_buffer, dtype=np.float64).reshape(height, width)
    seg = np.asarray(seg, dtype=np.int32).reshape(height, width)
    # OpenGL depth buffer [0, 1] -> metric z
    z = far * near / (far - (far - near) * d)
    z[d >= 1.0 - 1e-7] = 0.0
    return z.astype(np.float32), seg


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(height, width, 3) float64: camera-frame direction of each pixel with z = 1."""
    u = np.arange(width, dtype=np.float64)
    v = np.arange(height, dtype=np.float64)
    uu, vv = np.meshgrid(u, v)
    return np.stack(
        [(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], axis=-1
    )


def backproject(depth: np.ndarray, K: np.ndarray, base_from_camera: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Points of a depth image in the base frame.

    depth : (H, W) float, z in metres, 0 (or non-finite) = no return
    Returns (points (n, 3) float64 in the base frame, flat pixel indices (n,) int64).
    """
    depth = np.asarray(depth, dtype=np.float64)
    H, W = depth.shape
    rays = pixel_rays(K, W, H).reshape(-1, 3)
    z = depth.reshape(-1)
    valid = np.flatnonzero(np.isfinite(z) & (z > 0))
    p_cam = rays[valid] * z[valid, None]
    p_base = p_cam @ base_from_camera[:3, :3].T + base_from_camera[:3, 3]
    return p_base, valid
