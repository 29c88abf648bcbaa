"""Lens distortion: distort and undistort points and images (numpy; OpenCV only for resampling).

One lens description, :class:`Lens`, is shared by the real-data importer (undistort a COLMAP
camera to a pinhole) and the simulator (render a pinhole, then distort it into a raw lens image):
both must use the same formulas, so both call this module.

Conventions (DESIGN.md):

- Pixels: the centre of pixel (u, v) has coordinates (u, v) (OpenCV's convention; COLMAP's
  differs by 0.5, convert before calling, see ``real/colmap.py``). ``K`` is 3x3
  ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` in that convention, zero skew.
- Normalised coordinates: ``(x, y) = (X / Z, Y / Z)`` of a camera-frame point (OpenCV axes,
  x right, y down, z forward). "Undistorted" means the ideal pinhole ``(x, y)``; "distorted"
  means where the lens puts it, ``u = fx * x_d + cx``, ``v = fy * y_d + cy``.
- Sizes are ``(W, H)`` as in OpenCV; images are ``(H, W)`` or ``(H, W, C)``; maps are ``(H, W)``.

Models (names and parameter order as COLMAP's camera models, which are OpenCV's formulas):

- ``PINHOLE``: no distortion, no parameters.
- ``OPENCV`` ``(k1, k2, p1, p2)``: with ``r2 = x^2 + y^2``,
  ``x_d = x (1 + k1 r2 + k2 r2^2) + 2 p1 x y + p2 (r2 + 2 x^2)``,
  ``y_d = y (1 + k1 r2 + k2 r2^2) + p1 (r2 + 2 y^2) + 2 p2 x y``
  (OpenCV's ``projectPoints`` with ``distCoeffs = (k1, k2, p1, p2)``).
- ``OPENCV_FISHEYE`` ``(k1, k2, k3, k4)``: with ``r = sqrt(x^2 + y^2)``, ``theta = atan(r)``,
  ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``,
  ``(x_d, y_d) = (theta_d / r) (x, y)`` (OpenCV's ``cv2.fisheye`` model). Only rays in front of
  the camera (theta < 90 degrees) have normalised coordinates; wider ones are NaN here.

Inverting the distortion (:func:`undistort_points`) is a per-point Newton iteration; a point
where it does not converge (outside the domain where the polynomial is monotonic) is NaN, and
the images get 0 there, never a wrong value.

Resampling uses ``cv2.remap`` (imported inside the functions so ``import endosim`` stays light).
Its bilinear weights are quantised to 1/32 px (OpenCV's INTER_TAB_SIZE); the maps are exact
float32 coordinates. Resample depth with ``interpolation="nearest"`` (bilinear would blend across
depth edges), or better, cast the rays of :func:`raw_pixel_rays` for an exact raw-lens depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from endosim import EndosimError

# Distortion parameter names per model, in COLMAP's order (after fx fy cx cy).
PARAM_NAMES: dict[str, tuple[str, ...]] = {
    "PINHOLE": (),
    "OPENCV": ("k1", "k2", "p1", "p2"),
    "OPENCV_FISHEYE": ("k1", "k2", "k3", "k4"),
}

_NEWTON_STEPS = 30
# A Newton result is accepted when re-distorting it lands this close to the target
# (normalised units; 1e-9 is ~1e-6 px for a 1000 px focal length).
_NEWTON_TOL = 1e-9
_INTERPOLATION = {"linear": 1, "nearest": 0, "cubic": 2}   # cv2.INTER_* values


class LensError(EndosimError):
    """A lens description that cannot be used (unknown model, wrong parameter count)."""


@dataclass(frozen=True)
class Lens:
    """A lens distortion model: ``model`` (a key of :data:`PARAM_NAMES`) and its ``params``.

    ``Lens()`` is the ideal pinhole. ``Lens("OPENCV", (k1, k2, p1, p2))``,
    ``Lens("OPENCV_FISHEYE", (k1, k2, k3, k4))``. The focal lengths and principal point are not
    part of the lens: they are the ``K`` passed next to it.
    """

    model: str = "PINHOLE"
    params: tuple[float, ...] = ()

    def __post_init__(self):
        if self.model not in PARAM_NAMES:
            raise LensError(f"unknown lens model {self.model!r} (known: {', '.join(PARAM_NAMES)})")
        params = tuple(float(p) for p in self.params)
        names = PARAM_NAMES[self.model]
        if len(params) != len(names):
            raise LensError(f"lens model {self.model} takes {len(names)} parameters "
                            f"({' '.join(names) or 'none'}), got {len(params)}")
        if not all(np.isfinite(params)):
            raise LensError(f"lens {self.model} parameters must be finite, got {params}")
        object.__setattr__(self, "params", params)

    @property
    def is_pinhole(self) -> bool:
        """True when the lens does not distort (PINHOLE, or all coefficients zero)."""
        return not any(self.params)

    def to_dict(self) -> dict:
        """``{"model": ..., "k1": ..., ...}``, for meta.json; :meth:`from_dict` reads it back."""
        return {"model": self.model, **dict(zip(PARAM_NAMES[self.model], self.params))}

    @classmethod
    def from_dict(cls, d: dict) -> "Lens":
        model = d.get("model", "PINHOLE")
        if model not in PARAM_NAMES:
            raise LensError(f"unknown lens model {model!r} (known: {', '.join(PARAM_NAMES)})")
        return cls(model, tuple(d[name] for name in PARAM_NAMES[model]))


# --------------------------------------------------------------------------------------------
# Points


def distort_points(xy: np.ndarray, lens: Lens) -> np.ndarray:
    """Undistorted normalised coordinates (..., 2) -> distorted normalised coordinates (..., 2)."""
    xy = np.asarray(xy, dtype=np.float64)
    if lens.is_pinhole:
        return xy.copy()
    x, y = xy[..., 0], xy[..., 1]
    if lens.model == "OPENCV":
        k1, k2, p1, p2 = lens.params
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=-1)
    # OPENCV_FISHEYE
    r = np.hypot(x, y)
    theta = np.arctan(r)
    scale = _fisheye_theta_d(theta, lens.params) / np.where(r > 0, r, 1.0)
    scale = np.where(r > 0, scale, 1.0)   # theta_d / r -> 1 at the optical axis
    return xy * scale[..., None]


def undistort_points(xy_d: np.ndarray, lens: Lens) -> np.ndarray:
    """Distorted normalised coordinates (..., 2) -> undistorted (..., 2); NaN where not invertible.

    Newton's method from the distorted point itself; the result re-distorts to within 1e-9.
    """
    xy_d = np.asarray(xy_d, dtype=np.float64)
    if lens.is_pinhole:
        return xy_d.copy()
    if lens.model == "OPENCV":
        out = _undistort_opencv(xy_d, lens.params)
    else:
        out = _undistort_fisheye(xy_d, lens.params)
    with np.errstate(invalid="ignore"):
        err = np.linalg.norm(distort_points(out, lens) - xy_d, axis=-1)
        bad = ~(err <= _NEWTON_TOL * np.maximum(1.0, np.linalg.norm(xy_d, axis=-1)))
    out[bad] = np.nan
    return out


def _undistort_opencv(xy_d: np.ndarray, params) -> np.ndarray:
    k1, k2, p1, p2 = params
    xd, yd = xy_d[..., 0], xy_d[..., 1]
    x, y = xd.copy(), yd.copy()
    with np.errstate(all="ignore"):   # diverging points become NaN/inf and are rejected after
        for _ in range(_NEWTON_STEPS):
            r2 = x * x + y * y
            radial = 1 + k1 * r2 + k2 * r2 * r2
            fx = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xd
            fy = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - yd
            dr = 2 * (k1 + 2 * k2 * r2)          # d radial / d r2 * 2 (times x or y below)
            a = radial + x * x * dr + 2 * p1 * y + 6 * p2 * x     # d fx / dx
            b = x * y * dr + 2 * p1 * x + 2 * p2 * y              # d fx / dy
            c = x * y * dr + 2 * p1 * x + 2 * p2 * y              # d fy / dx (= d fx / dy)
            d = radial + y * y * dr + 6 * p1 * y + 2 * p2 * x     # d fy / dy
            det = a * d - b * c
            x = x - (d * fx - b * fy) / det
            y = y - (a * fy - c * fx) / det
    return np.stack([x, y], axis=-1)


def _fisheye_theta_d(theta: np.ndarray, params) -> np.ndarray:
    k1, k2, k3, k4 = params
    t2 = theta * theta
    return theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))


def _undistort_fisheye(xy_d: np.ndarray, params) -> np.ndarray:
    k1, k2, k3, k4 = params
    r_d = np.hypot(xy_d[..., 0], xy_d[..., 1])
    theta = r_d.copy()
    with np.errstate(all="ignore"):
        for _ in range(_NEWTON_STEPS):
            t2 = theta * theta
            slope = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
            theta = theta - (_fisheye_theta_d(theta, params) - r_d) / slope
        theta = np.where((theta >= 0) & (theta < np.pi / 2), theta, np.nan)
        scale = np.where(r_d > 0, np.tan(theta) / np.where(r_d > 0, r_d, 1.0), 1.0)
    return xy_d * scale[..., None]


def project_points(X_cam: np.ndarray, K: np.ndarray, lens: Lens) -> np.ndarray:
    """Camera-frame points (..., 3) (z > 0) -> distorted pixel coordinates (..., 2)."""
    X_cam = np.asarray(X_cam, dtype=np.float64)
    xy = distort_points(X_cam[..., :2] / X_cam[..., 2:3], lens)
    return _to_pixels(xy, K)


def _to_pixels(xy: np.ndarray, K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    return np.stack([K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2],
                     K[1, 1] * xy[..., 1] + K[1, 2]], axis=-1)


def _from_pixels(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    y = (uv[..., 1] - K[1, 2]) / K[1, 1]
    x = (uv[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x, y], axis=-1)


def _pixel_grid(size: tuple[int, int]) -> np.ndarray:
    """(H, W, 2) coordinates (u, v) of every pixel centre of an image of size (W, H)."""
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return np.stack([u, v], axis=-1)


def raw_pixel_rays(K_raw: np.ndarray, lens: Lens, size_raw: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) camera-frame ray directions (z = 1) through the centres of the raw lens image's
    pixels; NaN where the lens cannot be inverted. Casting these gives exact raw-lens depth."""
    xy = undistort_points(_from_pixels(_pixel_grid(size_raw), K_raw), lens)
    return np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)


# --------------------------------------------------------------------------------------------
# Maps and images


def undistort_maps(K_raw: np.ndarray, lens: Lens, K_out: np.ndarray,
                   size_out: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Maps (map_x, map_y), each (H_out, W_out) float32: the raw-image pixel coordinates that
    each pixel of the undistorted pinhole (K_out, size_out) samples. NaN never occurs (the
    distortion is a polynomial); points outside the raw image give 0 when remapped."""
    xy = _from_pixels(_pixel_grid(size_out), K_out)
    uv = _to_pixels(distort_points(xy, lens), K_raw)
    return uv[..., 0].astype(np.float32), uv[..., 1].astype(np.float32)


def distort_maps(K_pinhole: np.ndarray, lens: Lens, K_raw: np.ndarray,
                 size_raw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Maps (map_x, map_y), each (H_raw, W_raw) float32: the pinhole-image pixel coordinates
    (intrinsics K_pinhole) that each pixel of the distorted raw image (K_raw, lens, size_raw)
    samples. Pixels where the lens is not invertible get -1e6 (outside any image, so 0)."""
    xy = undistort_points(_from_pixels(_pixel_grid(size_raw), K_raw), lens)
    uv = np.nan_to_num(_to_pixels(xy, K_pinhole), nan=-1e6, posinf=-1e6, neginf=-1e6)
    return uv[..., 0].astype(np.float32), uv[..., 1].astype(np.float32)


def remap(img: np.ndarray, map_x: np.ndarray, map_y: np.ndarray,
          interpolation: str = "linear") -> np.ndarray:
    """Sample ``img`` (H_src, W_src[, C]) at (map_x, map_y) -> (H, W[, C]), same dtype.

    interpolation: "linear" (images), "nearest" (depth, labels), "cubic". Samples outside the
    source are 0 (a sample within one pixel of the border blends with that 0 under "linear").
    """
    import cv2
    if interpolation not in _INTERPOLATION:
        raise ValueError(f"interpolation must be one of {sorted(_INTERPOLATION)}, got {interpolation!r}")
    img = np.asarray(img)
    return cv2.remap(np.ascontiguousarray(img), map_x, map_y, _INTERPOLATION[interpolation],
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def sampled_inside(map_x: np.ndarray, map_y: np.ndarray, size_src: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: True where the map samples inside the source image of size (W, H) (every
    bilinear tap inside, so the output pixel owes nothing to the zero border)."""
    w, h = size_src
    return (map_x >= 0) & (map_x <= w - 1) & (map_y >= 0) & (map_y <= h - 1)


def undistort_image(img: np.ndarray, K_raw: np.ndarray, lens: Lens, K_out: np.ndarray,
                    size_out: tuple[int, int], interpolation: str = "linear") -> np.ndarray:
    """Raw lens image (H_raw, W_raw[, C]) -> pinhole image (H_out, W_out[, C]) with K_out.

    For many frames of one camera, build :func:`undistort_maps` once and call :func:`remap`.
    """
    return remap(img, *undistort_maps(K_raw, lens, K_out, size_out), interpolation)


def distort_image(img: np.ndarray, K_pinhole: np.ndarray, lens: Lens, K_raw: np.ndarray,
                  size_raw: tuple[int, int], interpolation: str = "linear") -> np.ndarray:
    """Pinhole image (H, W[, C]) with K_pinhole -> what the lens (K_raw, lens) records,
    (H_raw, W_raw[, C]). The inverse of :func:`undistort_image` where both images see the scene.

    To cover the whole raw image, render the pinhole with
    ``choose_pinhole(K_raw, lens, size_raw, balance=1.0, size_out=...)``.
    """
    return remap(img, *distort_maps(K_pinhole, lens, K_raw, size_raw), interpolation)


# --------------------------------------------------------------------------------------------
# Choosing the output pinhole


def choose_pinhole(K_raw: np.ndarray, lens: Lens, size_raw: tuple[int, int], *,
                   balance: float = 0.0, size_out: tuple[int, int] | None = None) -> np.ndarray:
    """A centred square-pixel pinhole K (3, 3) of size ``size_out`` (default ``size_raw``) to
    undistort the raw camera into; its optical axis is the raw camera's.

    ``balance`` 0: the largest focal length at which every output pixel still sees the raw
    image (no empty border, the raw image's rim is cropped); 1: the smallest at which the whole
    raw image fits in the output (empty corners); in between, the focal length is interpolated
    linearly (as OpenCV's ``fisheye.estimateNewCameraMatrixForUndistortRectify`` does). Rays at
    or beyond 90 degrees (fisheye) fit in no pinhole and are left out.

    The undistorted raw outline (pixel edges, one sample per pixel) is a star-shaped region
    around the axis; the centred rectangle of half-size (W/2, H/2) / f contains a boundary point
    b exactly when f < g(b) = min(W / 2|b_x|, H / 2|b_y|), so the crop focal is max g and the
    fit-all focal is min g.
    """
    if not 0.0 <= balance <= 1.0:
        raise ValueError(f"balance must be in [0, 1], got {balance}")
    w, h = size_raw
    w_out, h_out = size_out or size_raw
    us, vs = np.arange(-0.5, w), np.arange(-0.5, h)   # pixel edges, one sample per pixel
    edge = np.concatenate([
        np.stack([us, np.full_like(us, -0.5)], 1), np.stack([us, np.full_like(us, h - 0.5)], 1),
        np.stack([np.full_like(vs, -0.5), vs], 1), np.stack([np.full_like(vs, w - 0.5), vs], 1)])
    b = undistort_points(_from_pixels(edge, K_raw), lens)
    b = b[np.isfinite(b).all(axis=1)]
    if not len(b):
        raise LensError(f"lens {lens.model} {lens.params}: no point of the image outline can be undistorted")
    with np.errstate(divide="ignore"):
        g = np.minimum(w_out / 2 / np.abs(b[:, 0]), h_out / 2 / np.abs(b[:, 1]))
    f_crop, f_all = float(g.max()), float(g.min())
    f = (1 - balance) * f_crop + balance * f_all
    return np.array([[f, 0.0, (w_out - 1) / 2], [0.0, f, (h_out - 1) / 2], [0.0, 0.0, 1.0]])
