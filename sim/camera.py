"""Pinhole camera: intrinsics, pixel rays, OpenCV <-> Mitsuba axes, ray length -> z-depth.

Conventions (docs/design.md, "Conventions"): OpenCV camera axes (x right, y down, z forward); the centre of pixel
(u, v) has coordinates (u, v), so a centred camera has cx = (W - 1) / 2. This is the only module
that knows Mitsuba's camera axes (x left, y up, z forward).
"""

from __future__ import annotations

import numpy as np

from endosim.lens import Lens, LensError, fold_angle, project_rays

__all__ = ["intrinsics", "model_camera", "pixel_rays", "ray_length_to_z", "opencv_to_mitsuba", "project"]

# Mitsuba's look_at frame is OpenCV's rotated 180 degrees about z (measured here: a point to the
# world's +x of the optical axis renders left of centre). Applying it on the right of a
# camera-to-world pose converts the camera frame; it is its own inverse.
OPENCV_TO_MITSUBA = np.diag([-1.0, -1.0, 1.0, 1.0])


def intrinsics(width: int, height: int, fov_x_deg: float) -> np.ndarray:
    """3x3 K of a centred pinhole with square pixels and horizontal field of view fov_x_deg.

    The horizontal FOV spans the full image width W (from the left edge of pixel 0 to the right
    edge of pixel W-1), which is how Mitsuba's `perspective` sensor defines `fov` on axis x.
    """
    f = 0.5 * width / np.tan(0.5 * np.radians(fov_x_deg))
    return np.array([[f, 0.0, (width - 1) / 2.0],
                     [0.0, f, (height - 1) / 2.0],
                     [0.0, 0.0, 1.0]])


def model_camera(width: int, height: int, fov_deg: float, model: str = "pinhole", fov_axis: str = "x",
                 lens_params: tuple[float, ...] = ()) -> tuple[np.ndarray, Lens]:
    """(K, lens) of a centred camera of any model (endosim.config.CameraConfig) whose field of
    view spans fov_deg across the image width (fov_axis "x") or its diagonal, edge to edge.

    The focal length (a0 for the omnidirectional model) is where the ray at fov_deg / 2 lands
    on the half-extent: the model is projected with focal length 1, then scaled. A pinhole with
    fov_axis "x" is exactly :func:`intrinsics`.
    """
    half = 0.5 * (width if fov_axis == "x" else float(np.hypot(width, height)))
    if model == "pinhole":
        lens, unit = Lens(), Lens()
    elif model == "opencv_fisheye":
        lens = unit = Lens("OPENCV_FISHEYE", tuple(lens_params))
    elif model == "omnidirectional":
        unit = Lens("OMNIDIRECTIONAL", (*lens_params, 1.0, 0.0, 0.0))
    else:
        raise LensError(f"unknown camera model {model!r} (known: pinhole, opencv_fisheye, omnidirectional)")
    if model == "pinhole" and fov_axis == "x":
        return intrinsics(width, height, fov_deg), lens
    t = 0.5 * np.radians(fov_deg)
    s = float(project_rays(np.array([np.sin(t), 0.0, np.cos(t)]), np.eye(3), unit)[0])
    if not s > 0:
        raise LensError(f"camera model {model} {list(lens_params)}: the ray at fov_deg / 2 = {np.degrees(t):g} "
                        f"degrees is beyond the lens's fold ({np.degrees(fold_angle(unit, np.eye(3))):.4g} "
                        "degrees): narrow fov_deg or change lens_params")
    f = half / s
    if model == "omnidirectional":
        c2, c3, c4 = lens_params                     # f(rho) = a0 (1 + c2 (rho/a0)^2 + ...)
        lens = Lens("OMNIDIRECTIONAL", (c2 / f, c3 / f**2, c4 / f**3, 1.0, 0.0, 0.0))
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]]), lens


def pixel_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, 3) camera-frame directions through the pixel centres, with z = 1 (not unit length).

    With z = 1, a hit at distance t along the *unit* direction has z-depth t / |d|.
    """
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    x = (u - K[0, 2]) / K[0, 0]
    y = (v - K[1, 2]) / K[1, 1]
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def ray_length_to_z(length: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Distance along each pixel-centre ray (H, W) -> z-depth along the optical axis (H, W)."""
    h, w = length.shape
    d = pixel_rays(K, w, h)
    return length / np.linalg.norm(d, axis=-1)


def opencv_to_mitsuba(pose_world_cam: np.ndarray) -> np.ndarray:
    """OpenCV camera-to-world (4x4) -> the to_world matrix of a Mitsuba sensor or spot light."""
    return pose_world_cam @ OPENCV_TO_MITSUBA


def project(K: np.ndarray, X_cam: np.ndarray) -> np.ndarray:
    """(..., 3) camera-frame points -> (..., 2) pixel coordinates (u, v)."""
    x = X_cam @ K.T
    return x[..., :2] / x[..., 2:3]
