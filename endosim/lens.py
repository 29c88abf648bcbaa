"""Lens distortion: distort and undistort points and images (numpy; OpenCV only for resampling).

One lens description, :class:`Lens`, is shared by the real-data importer (undistort a COLMAP
camera to a pinhole) and the simulator (render a pinhole, then distort it into a raw lens image):
both must use the same formulas, so both call this module.

Conventions (docs/design.md, "Conventions"):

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
  the camera (theta < 90 degrees) have normalised coordinates; wider ones are NaN here, but
  :func:`unproject_pixels` / :func:`project_rays` follow the same formula on the unit sphere up to
  the lens's fold angle (at most 180 degrees), so a 170-degree fisheye works through those.
- ``OMNIDIRECTIONAL`` ``(a2, a3, a4, s11, s12, s21)``: Scaramuzza's polynomial model
  (Scaramuzza, Martinelli, Siegwart, "A toolbox for easily calibrating omnidirectional
  cameras", IROS 2006; OCamCalib), with ``a1 = 0`` as the toolbox fixes it and ``a0 = K[0, 0]``
  (K holds ``[[a0, 0, cx], [0, a0, cy]]``, the model's pinhole on its axis). A pixel
  ``(u, v)`` gives ``(u'', v'') = S^-1 (u - cx, v - cy)`` with the stretch matrix
  ``S = [[s11, s12], [s21, 1]]`` and the ray ``(u'', v'', a0 + a2 rho^2 + a3 rho^3 + a4 rho^4)``,
  ``rho = |(u'', v'')|``, in OpenCV axes (z forward, so a0 > 0, as C3VD's calibration; an
  OCamCalib file written with z backwards negates every a). It has no normalised coordinates:
  only :func:`unproject_pixels` and :func:`project_rays` take it (the other functions refuse).

Where a lens is one-to-one. The radial polynomials turn back at a finite radius for many
calibrations (``k1 < 0`` alone: ``r_d = r (1 + k1 r^2)`` peaks at ``r = 1 / sqrt(-3 k1)``): beyond
that radius a ray lands where a smaller one already lands, and a raw pixel there would be used
for two rays (a mirrored ghost). :func:`monotonic_radius` is that radius (the first zero of
``d r_d / d r``; for the fisheye the first zero of ``d theta_d / d theta``, at most 90 degrees).
The lens's domain is the open disk inside it (:func:`in_domain`, which also checks the round
trip where tangential terms bend the rays). Outside it:

- :func:`undistort_points` gives NaN (also where its Newton iteration does not converge);
- :func:`undistort_maps` and :func:`distort_maps` point outside any image, so
  :func:`remap` gives 0 and :func:`sampled_inside` is False: such pixels are black, and their
  depth must be set to 0 with that mask, never a wrong value;
- :func:`choose_pinhole` keeps its output inside the domain.

Resampling uses ``cv2.remap`` (imported inside the functions so ``import endosim`` stays light).
Its bilinear weights are quantised to 1/32 px (OpenCV's INTER_TAB_SIZE); the maps are exact
float32 coordinates. Resample depth with ``interpolation="nearest"`` (bilinear would blend across
depth edges), or better, cast the rays of :func:`raw_pixel_rays` for an exact raw-lens depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from endosim import EndosimError

__all__ = [
    "RADIAL_MODELS", "LensError", "Lens", "resize_intrinsics", "resize_camera", "distort_points", "undistort_points",
    "monotonic_radius", "in_domain", "fold_angle", "unproject_pixels", "project_rays", "camera_meta",
    "lens_from_camera_meta", "radial_camera", "pixel_ray_grid", "omni_fold_radius", "project_points", "pixel_centres",
    "raw_pixel_rays", "undistort_maps", "distort_maps", "remap", "sampled_inside", "undistort_image", "distort_image",
    "choose_pinhole",
]

# Distortion parameter names per model, in COLMAP's order (after fx fy cx cy).
PARAM_NAMES: dict[str, tuple[str, ...]] = {
    "PINHOLE": (),
    "OPENCV": ("k1", "k2", "p1", "p2"),
    "OPENCV_FISHEYE": ("k1", "k2", "k3", "k4"),
    "OMNIDIRECTIONAL": ("a2", "a3", "a4", "s11", "s12", "s21"),
}
# Models described by a ray on the unit sphere rather than by normalised (x/z, y/z) coordinates.
RAY_ONLY_MODELS = ("OMNIDIRECTIONAL",)
RADIAL_MODELS = ("OPENCV_FISHEYE", "OMNIDIRECTIONAL")   # the radially symmetric wide-angle lenses (radial_camera)

_NEWTON_STEPS = 30
# A Newton result is accepted when re-distorting it lands this close to the target
# (normalised units; 1e-9 is ~1e-6 px for a 1000 px focal length).
_NEWTON_TOL = 1e-9
# Undistorting a distorted point must give the point back to this much (normalised units) for
# the point to count as inside the lens's domain (see in_domain).
_ROUND_TRIP_TOL = 1e-6
# Maps send pixels outside the lens's domain here: outside any image, so remap gives 0.
_OUTSIDE = -1e6
# choose_pinhole samples the raw outline this many times per pixel and keeps this relative
# margin on the focal length, so that the discrete outline and float32 maps cannot put an
# extreme output pixel a hair outside the raw image (1e-5 of a 320 px half-width: 3e-3 px).
_OUTLINE_SAMPLES_PER_PIXEL = 4
_FOCAL_MARGIN = 1e-5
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
        """True when the lens does not distort: PINHOLE, or OPENCV with all coefficients zero.

        OPENCV_FISHEYE with zero coefficients is not a pinhole: it is the equidistant fisheye
        (``theta_d = theta``), a lens of its own.
        """
        return self.model == "PINHOLE" or (self.model == "OPENCV" and not any(self.params))

    def to_dict(self) -> dict:
        """``{"model": ..., "k1": ..., ...}``, for meta.json; :meth:`from_dict` reads it back."""
        return {"model": self.model, **dict(zip(PARAM_NAMES[self.model], self.params))}

    @classmethod
    def from_dict(cls, d: dict) -> "Lens":
        model = d.get("model", "PINHOLE")
        if model not in PARAM_NAMES:
            raise LensError(f"unknown lens model {model!r} (known: {', '.join(PARAM_NAMES)})")
        missing = [name for name in PARAM_NAMES[model] if name not in d]
        if missing:
            raise LensError(f"lens {model} needs {' '.join(PARAM_NAMES[model])}; "
                            f"missing: {' '.join(missing)} (got {d})")
        return cls(model, tuple(d[name] for name in PARAM_NAMES[model]))


# --------------------------------------------------------------------------------------------
# Points


def resize_intrinsics(K: np.ndarray, old_size: tuple[int, int], new_size: tuple[int, int]) -> np.ndarray:
    """K for an image resized from (W, H) to (W', H'). Pixel centres sit at integers, so the
    image edge is at -0.5 and a coordinate maps as u' = s (u + 0.5) - 0.5 (docs/design.md: pixel
    (u, v) has its centre at (u, v)). One function for the trainer's resizing and the dataset
    converters'."""
    sx, sy = new_size[0] / old_size[0], new_size[1] / old_size[1]
    K2 = np.array(K, dtype=np.float64)
    K2[0, 0], K2[0, 1], K2[0, 2] = K[0, 0] * sx, K[0, 1] * sx, sx * (K[0, 2] + 0.5) - 0.5
    K2[1, 1], K2[1, 2] = K[1, 1] * sy, sy * (K[1, 2] + 0.5) - 0.5
    return K2


def resize_camera(K: np.ndarray, lens: Lens, old_size: tuple[int, int],
                  new_size: tuple[int, int]) -> tuple[np.ndarray, Lens]:
    """(K, lens) of an image resized from (W, H) to (W', H'), pixel centres kept as in
    :func:`resize_intrinsics`: every ray lands at u' = sx (u + 0.5) - 0.5, v' = sy (v + 0.5) - 0.5.

    The pinhole, OpenCV and fisheye models distort normalised coordinates, so K alone changes.
    Scaramuzza's polynomial is in pixels: with p' = sy p (rho' = sy rho) the same ray needs
    a0' = sy a0, a_k' = a_k / sy^(k-1), and the stretch's first row times sx / sy (its s22 stays 1).
    """
    K2 = resize_intrinsics(K, old_size, new_size)
    if lens.model != "OMNIDIRECTIONAL":
        return K2, lens
    sx, sy = new_size[0] / old_size[0], new_size[1] / old_size[1]
    a2, a3, a4, s11, s12, s21 = lens.params
    a0 = _omni_a0(K)
    K2[0, 0] = K2[1, 1] = a0 * sy
    K2[0, 1] = 0.0
    return K2, Lens(lens.model, (a2 / sy, a3 / sy ** 2, a4 / sy ** 3, s11 * sx / sy, s12 * sx / sy, s21))


def distort_points(xy: np.ndarray, lens: Lens) -> np.ndarray:
    """Undistorted normalised coordinates (..., 2) -> distorted normalised coordinates (..., 2)."""
    xy = np.asarray(xy, dtype=np.float64)
    _refuse_ray_only(lens, "distort_points")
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

    Newton's method from the distorted point itself; the result re-distorts to within 1e-9 and
    lies inside :func:`monotonic_radius` (a root beyond it is a ray the lens folds back onto
    this point, not the one the calibration describes: NaN).
    """
    xy_d = np.asarray(xy_d, dtype=np.float64)
    _refuse_ray_only(lens, "undistort_points")
    if lens.is_pinhole:
        return xy_d.copy()
    if lens.model == "OPENCV":
        out = _undistort_opencv(xy_d, lens.params)
    else:
        out = _undistort_fisheye(xy_d, lens.params)
    with np.errstate(invalid="ignore"):
        err = np.linalg.norm(distort_points(out, lens) - xy_d, axis=-1)
        bad = ~(err <= _NEWTON_TOL * np.maximum(1.0, np.linalg.norm(xy_d, axis=-1)))
        bad |= ~(np.linalg.norm(out, axis=-1) < monotonic_radius(lens))
    out[bad] = np.nan
    return out


def monotonic_radius(lens: Lens) -> float:
    """The undistorted normalised radius ``r = |(x, y)|`` where the lens's radial distortion
    stops growing (``inf`` if it never does); the lens is one-to-one inside it.

    OPENCV: the first positive zero of ``d r_d / d r = 1 + 3 k1 r^2 + 5 k2 r^4`` (the tangential
    terms are left to :func:`in_domain`'s round trip). OPENCV_FISHEYE: ``tan`` of the first
    positive zero of ``d theta_d / d theta = 1 + 3 k1 theta^2 + ... + 9 k4 theta^8``, or of 90
    degrees (a pinhole has no ray beyond), whichever comes first.
    """
    _refuse_ray_only(lens, "monotonic_radius")
    if lens.is_pinhole:
        return float("inf")
    if lens.model == "OPENCV":
        k1, k2 = lens.params[:2]
        t = _first_positive_root([5 * k2, 3 * k1, 1.0])          # t = r^2
        return float(np.sqrt(t))
    theta = fold_angle(lens)
    return float(np.tan(theta)) if theta < np.pi / 2 else float("inf")


def _first_positive_root(coeffs) -> float:
    """Smallest positive real root of the polynomial (highest power first), or inf."""
    coeffs = np.trim_zeros(np.asarray(coeffs, dtype=np.float64), "f")
    if len(coeffs) < 2:
        return float("inf")
    roots = np.roots(coeffs)
    real = roots.real[(np.abs(roots.imag) <= 1e-12 * np.maximum(1.0, np.abs(roots.real))) & (roots.real > 0)]
    return float(real.min()) if real.size else float("inf")


def in_domain(xy: np.ndarray, lens: Lens) -> np.ndarray:
    """(...,) bool: True where the undistorted normalised point ``xy`` (..., 2) is inside the
    lens's one-to-one domain: inside :func:`monotonic_radius`, and (with tangential terms)
    undistorting its distorted position gives it back. Elsewhere the raw pixel it lands on
    belongs to another ray, and an image must not take it."""
    xy = np.asarray(xy, dtype=np.float64)
    if lens.is_pinhole:
        return np.isfinite(xy).all(axis=-1)
    with np.errstate(invalid="ignore"):
        ok = np.linalg.norm(xy, axis=-1) < monotonic_radius(lens)
        if lens.model == "OPENCV" and any(lens.params[2:]):
            back = undistort_points(distort_points(xy, lens), lens)
            ok &= np.linalg.norm(back - xy, axis=-1) <= _ROUND_TRIP_TOL * np.maximum(
                1.0, np.linalg.norm(xy, axis=-1))
    return ok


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
            step_x, step_y = (d * fx - b * fy) / det, (a * fy - c * fx) / det
            x, y = x - step_x, y - step_y
            if not _moving(step_x, x) and not _moving(step_y, y):
                break
    return np.stack([x, y], axis=-1)


def _moving(step: np.ndarray, x: np.ndarray) -> bool:
    """Whether any finite Newton step is still above rounding (NaN compares False: diverged)."""
    return bool(np.any(np.abs(step) > 1e-15 * (1.0 + np.abs(x))))


def _fisheye_theta_d(theta: np.ndarray, params) -> np.ndarray:
    k1, k2, k3, k4 = params
    t2 = theta * theta
    return theta * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))


def _fisheye_theta(r_d: np.ndarray, params) -> np.ndarray:
    """The angle theta off the axis whose theta_d is r_d (Newton from theta = r_d); not yet
    checked against the fold angle (callers do)."""
    k1, k2, k3, k4 = params
    theta = np.array(r_d, dtype=np.float64)
    with np.errstate(all="ignore"):
        for _ in range(_NEWTON_STEPS):
            t2 = theta * theta
            slope = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
            step = (_fisheye_theta_d(theta, params) - r_d) / slope
            theta = theta - step
            if not _moving(step, theta):
                break
    return theta


def _undistort_fisheye(xy_d: np.ndarray, params) -> np.ndarray:
    r_d = np.hypot(xy_d[..., 0], xy_d[..., 1])
    theta = _fisheye_theta(r_d, params)
    with np.errstate(all="ignore"):
        theta = np.where((theta >= 0) & (theta < np.pi / 2), theta, np.nan)
        scale = np.where(r_d > 0, np.tan(theta) / np.where(r_d > 0, r_d, 1.0), 1.0)
    return xy_d * scale[..., None]


def _refuse_ray_only(lens: Lens, what: str) -> None:
    if lens.model in RAY_ONLY_MODELS:
        raise LensError(f"{what}: lens model {lens.model} has no normalised (x/z, y/z) coordinates; "
                        "use endosim.lens.unproject_pixels / project_rays")


# --------------------------------------------------------------------------------------------
# Rays on the unit sphere (every model, any angle up to the lens's fold)


def fold_angle(lens: Lens, K: np.ndarray | None = None) -> float:
    """The angle off the optical axis (radians) up to which the lens is one-to-one: rays at
    smaller angles have exactly one pixel, wider ones none (NaN in :func:`project_rays`).

    PINHOLE / OPENCV: 90 degrees (OPENCV folds earlier at :func:`monotonic_radius`, which
    :func:`project_rays` checks on the normalised radius). OPENCV_FISHEYE: the first positive zero
    of ``d theta_d / d theta = 1 + 3 k1 theta^2 + ... + 9 k4 theta^8``, at most 180 degrees.
    OMNIDIRECTIONAL (needs K for a0): the angle at :func:`omni_fold_radius`.
    """
    if lens.model == "OPENCV_FISHEYE":
        k1, k2, k3, k4 = lens.params
        theta = float(np.sqrt(_first_positive_root([9 * k4, 7 * k3, 5 * k2, 3 * k1, 1.0])))   # of theta^2
        return min(theta, np.pi)
    if lens.model == "OMNIDIRECTIONAL":
        if K is None:
            raise LensError("fold_angle: the omnidirectional model needs K (its a0 is K[0, 0])")
        a0 = _omni_a0(K)
        return float(_omni_angle(np.array(_omni_rho_max(lens, a0)), lens, a0))
    return np.pi / 2


def unproject_pixels(uv: np.ndarray, K: np.ndarray, lens: Lens) -> np.ndarray:
    """Pixel coordinates (..., 2) -> unit camera-frame ray directions (..., 3), OpenCV axes;
    NaN where no ray of the lens's one-to-one domain lands (beyond its fold). Rays may point
    more than 90 degrees off the axis (z < 0) for a wide fisheye."""
    uv = np.asarray(uv, dtype=np.float64)
    if lens.model == "OMNIDIRECTIONAL":
        return _omni_unproject(uv, K, lens)
    if lens.model != "OPENCV_FISHEYE":
        xy = undistort_points(_from_pixels(uv, K), lens)
        d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)
    xy_d = _from_pixels(uv, K)
    r_d = np.hypot(xy_d[..., 0], xy_d[..., 1])
    theta = _fisheye_theta(r_d, lens.params)
    with np.errstate(invalid="ignore"):
        ok = (theta >= 0) & (theta < fold_angle(lens))
        ok &= np.abs(_fisheye_theta_d(theta, lens.params) - r_d) <= _NEWTON_TOL * np.maximum(1.0, r_d)
    return _unit_ray(xy_d, r_d, np.where(ok, theta, np.nan))


def _unit_ray(xy: np.ndarray, r: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Unit rays at angle theta off the axis, in the azimuth of xy (|xy| = r; on the axis: +z)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(r > 0, np.sin(theta) / np.where(r > 0, r, 1.0), 0.0)
    s = np.where(np.isnan(theta), np.nan, s)
    return np.stack([xy[..., 0] * s, xy[..., 1] * s, np.cos(theta)], axis=-1)


def project_rays(X: np.ndarray, K: np.ndarray, lens: Lens) -> np.ndarray:
    """Camera-frame points or directions (..., 3), any direction -> pixel coordinates (..., 2);
    NaN where the lens has no pixel for it (beyond :func:`fold_angle`; for a pinhole, z <= 0)."""
    X = np.asarray(X, dtype=np.float64)
    if lens.model == "OMNIDIRECTIONAL":
        return _omni_project(X, K, lens)
    r = np.hypot(X[..., 0], X[..., 1])
    theta = np.arctan2(r, X[..., 2])
    if lens.model != "OPENCV_FISHEYE":
        with np.errstate(invalid="ignore", divide="ignore"):
            xy = X[..., :2] / X[..., 2:3]
            ok = (X[..., 2] > 0) & in_domain(np.where((X[..., 2] > 0)[..., None], xy, 0.0), lens)
        return np.where(ok[..., None], _to_pixels(distort_points(np.where(ok[..., None], xy, 0.0), lens), K), np.nan)
    theta_d = _fisheye_theta_d(theta, lens.params)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(r > 0, theta_d / np.where(r > 0, r, 1.0), 0.0)
    xy_d = X[..., :2] * scale[..., None]
    uv = _to_pixels(xy_d, K)
    uv[~(theta < fold_angle(lens))] = np.nan
    return uv


UNPROJECTION = {
    "PINHOLE": "ray = (x, y, 1) with x = (u - cx - s y) / fx, y = (v - cy) / fy",
    "OPENCV": "x_d, y_d from K as for PINHOLE; (x, y) undistorts them (OpenCV's projectPoints model, "
              "inverted by Newton); ray = (x, y, 1)",
    "OPENCV_FISHEYE": "x_d, y_d from K as for PINHOLE, r_d = |(x_d, y_d)|; theta solves "
                      "theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8) = r_d; "
                      "ray = (sin(theta) x_d / r_d, sin(theta) y_d / r_d, cos(theta)) (unit; z < 0 beyond 90 degrees)",
    "OMNIDIRECTIONAL": "(u'', v'') = [[s11, s12], [s21, 1]]^-1 (u - cx, v - cy), rho = |(u'', v'')|; "
                       "ray = (u'', v'', a0 + a2 rho^2 + a3 rho^3 + a4 rho^4), a0 = K[0][0] (Scaramuzza, OCamCalib)",
}


def camera_meta(lens: Lens, K: np.ndarray) -> dict:
    """meta.json's "camera": the model, its parameters, its one-to-one angle and its
    unprojection in words (pixel (u, v) -> camera-frame ray; K is meta.json's). Read back with
    :func:`lens_from_camera_meta`."""
    angle = fold_angle(lens, K) if lens.model in RADIAL_MODELS else np.pi / 2
    return {**lens.to_dict(), "fold_deg": float(np.degrees(angle)), "unprojection": UNPROJECTION[lens.model],
            "pixel_convention": "opencv (pixel centre of (u, v) at (u, v))"}


def lens_from_camera_meta(camera: dict | None) -> Lens:
    """The Lens of meta.json's "camera" (absent: the pinhole of K)."""
    if camera is None:
        return Lens()
    return Lens.from_dict({k: v for k, v in camera.items()
                           if k in ("model",) + PARAM_NAMES.get(camera.get("model"), ())})


def radial_camera(K: np.ndarray, lens: Lens, size_src: tuple[int, int], size_out: tuple[int, int] | None = None,
                  samples: int = 2048) -> dict:
    """A radially symmetric lens (OPENCV_FISHEYE, OMNIDIRECTIONAL) as tables for a differentiable
    projection elsewhere (train.geometry.LensCamera), at an image resized from size_src to
    size_out (pixel centres at integers, u' = s (u + 0.5) - 0.5):

    - ``rays`` (H', W', 3): the unit ray of every output pixel centre (back-projected exactly at
      its position in the source image);
    - ``theta_max``: the fold angle; ``radial`` (samples,): the lens's radius R(theta) at
      ``theta = theta_max * k / (samples - 1)`` in the model's own units;
    - ``affine`` (2, 3): output pixel = affine @ (R(theta) (cos phi, sin phi), 1), phi the ray's
      azimuth: K's focal lengths and centre (fisheye) or the stretch and centre (omni), resized.
    """
    if lens.model not in RADIAL_MODELS:
        raise LensError(f"radial_camera takes {' or '.join(RADIAL_MODELS)}, not {lens.model}")
    K = np.asarray(K, dtype=np.float64)
    size_out = size_out or size_src
    sx, sy = size_out[0] / size_src[0], size_out[1] / size_src[1]
    uv_out = pixel_centres(size_out)
    uv_src = np.stack([(uv_out[..., 0] + 0.5) / sx - 0.5, (uv_out[..., 1] + 0.5) / sy - 0.5], axis=-1)
    rays = unproject_pixels(uv_src, K, lens)
    theta_max = fold_angle(lens, K) * (1 - 1e-9)
    theta = np.linspace(0.0, theta_max, samples)
    dirs = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=1)
    if lens.model == "OPENCV_FISHEYE":
        radial = project_rays(dirs, np.eye(3), lens)[:, 0]                  # theta_d
        affine = K[:2].copy()
    else:
        a0 = _omni_a0(K)
        plain = Lens("OMNIDIRECTIONAL", (*lens.params[:3], 1.0, 0.0, 0.0))
        radial = project_rays(dirs, np.array([[a0, 0, 0], [0, a0, 0], [0, 0, 1.0]]), plain)[:, 0]   # rho
        affine = np.concatenate([_omni_stretch(lens), K[:2, 2:]], axis=1)
    affine[0] *= sx
    affine[1] *= sy
    affine[:, 2] += [0.5 * sx - 0.5, 0.5 * sy - 0.5]
    return {"rays": rays, "theta_max": float(theta_max), "radial": radial, "affine": affine}


def pixel_ray_grid(K: np.ndarray, lens: Lens, size: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) unit camera-frame rays through every pixel centre of a (W, H) image; NaN
    where the lens has none."""
    return unproject_pixels(pixel_centres(size), np.asarray(K, dtype=np.float64), lens)


def _omni_a0(K: np.ndarray) -> float:
    K = np.asarray(K, dtype=np.float64)
    if K[0, 0] != K[1, 1] or K[0, 1] != 0 or not K[0, 0] > 0:
        raise LensError(f"the omnidirectional model takes K = [[a0, 0, cx], [0, a0, cy], [0, 0, 1]] "
                        f"(a0 > 0; the stretch is the lens's s11 s12 s21), got {K.tolist()}")
    return float(K[0, 0])


def _omni_poly(rho: np.ndarray, lens: Lens, a0: float) -> np.ndarray:
    a2, a3, a4 = lens.params[:3]
    return a0 + rho * rho * (a2 + rho * (a3 + rho * a4))


def _omni_angle(rho: np.ndarray, lens: Lens, a0: float) -> np.ndarray:
    return np.arctan2(rho, _omni_poly(rho, lens, a0))


def _omni_stretch(lens: Lens) -> np.ndarray:
    s11, s12, s21 = lens.params[3:]
    S = np.array([[s11, s12], [s21, 1.0]])
    if not abs(np.linalg.det(S)) > 1e-12:
        raise LensError(f"omnidirectional stretch [[s11, s12], [s21, 1]] = {S.tolist()} is singular")
    return S


def omni_fold_radius(lens: Lens, a0: float) -> float:
    """The radius rho (pixels, after the stretch) where the omnidirectional ray's angle off the
    axis stops growing: the first positive zero of ``d/drho (rho / f(rho))``, i.e. of
    ``f - rho f' = a0 - a2 rho^2 - 2 a3 rho^3 - 3 a4 rho^4``; inf if it never stops."""
    a2, a3, a4 = lens.params[:3]
    return _first_positive_root([-3 * a4, -2 * a3, -a2, 0.0, a0])


def _omni_rho_max(lens: Lens, a0: float) -> float:
    """The fold radius, or where a model that never folds is within ~1e-6 rad of its last angle."""
    rho = omni_fold_radius(lens, a0)
    return rho if np.isfinite(rho) else 1e6 * a0


def _omni_unproject(uv: np.ndarray, K: np.ndarray, lens: Lens) -> np.ndarray:
    a0 = _omni_a0(K)
    K = np.asarray(K, dtype=np.float64)
    p = (uv - K[:2, 2]) @ np.linalg.inv(_omni_stretch(lens)).T
    rho = np.hypot(p[..., 0], p[..., 1])
    d = np.concatenate([p, _omni_poly(rho, lens, a0)[..., None]], axis=-1)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    d[~(rho < omni_fold_radius(lens, a0))] = np.nan
    return d


def _omni_project(X: np.ndarray, K: np.ndarray, lens: Lens) -> np.ndarray:
    """rho solves rho z - f(rho) r = 0 (the model's ray through rho is parallel to X): start
    from the inverse of the tabulated, increasing angle(rho), then polish with Newton steps."""
    a0 = _omni_a0(K)
    K = np.asarray(K, dtype=np.float64)
    a2, a3, a4 = lens.params[:3]
    rho_max = _omni_rho_max(lens, a0)
    # geometric spacing: a model that never folds is tabulated over many decades of rho
    rho_t = np.concatenate([[0.0], np.geomspace(min(1e-6 * a0, rho_max / 2), rho_max, 8192)])
    angle_t = _omni_angle(rho_t, lens, a0)
    r = np.hypot(X[..., 0], X[..., 1])
    z = X[..., 2]
    theta = np.arctan2(r, z)
    rho = np.interp(theta, angle_t, rho_t)
    with np.errstate(all="ignore"):
        for _ in range(_NEWTON_STEPS):
            h = rho * z - _omni_poly(rho, lens, a0) * r
            dh = z - rho * (2 * a2 + rho * (3 * a3 + rho * 4 * a4)) * r
            step = h / dh
            rho = rho - step
            if not _moving(step, rho):
                break
        scale = np.where(r > 0, rho / np.where(r > 0, r, 1.0), 0.0)
    uv = (X[..., :2] * scale[..., None]) @ _omni_stretch(lens).T + K[:2, 2]
    uv[~((theta < angle_t[-1]) & (rho >= 0) & (rho < rho_max))] = np.nan
    return uv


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


def pixel_centres(size: tuple[int, int]) -> np.ndarray:
    """(H, W, 2) coordinates (u, v) of every pixel centre of an image of size (W, H)."""
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return np.stack([u, v], axis=-1)


def raw_pixel_rays(K_raw: np.ndarray, lens: Lens, size_raw: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) camera-frame ray directions (z = 1) through the centres of the raw lens image's
    pixels; NaN where the lens cannot be inverted. Casting these gives exact raw-lens depth."""
    xy = undistort_points(_from_pixels(pixel_centres(size_raw), K_raw), lens)
    return np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)


# --------------------------------------------------------------------------------------------
# Maps and images


def undistort_maps(K_raw: np.ndarray, lens: Lens, K_out: np.ndarray,
                   size_out: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Maps (map_x, map_y), each (H_out, W_out) float32: the raw-image pixel coordinates that
    each pixel of the undistorted pinhole (K_out, size_out) samples.

    An output pixel whose ray is outside the lens's one-to-one domain (:func:`in_domain`:
    beyond the radius where the distortion folds back) gets -1e6, outside any image: the
    polynomial would put it on a raw pixel that belongs to a smaller ray, a mirrored ghost.
    So :func:`remap` gives 0 there and :func:`sampled_inside` is False; use that mask for depth.
    """
    xy = _from_pixels(pixel_centres(size_out), K_out)
    uv = _to_pixels(distort_points(xy, lens), K_raw)
    uv[~in_domain(xy, lens)] = _OUTSIDE
    return uv[..., 0].astype(np.float32), uv[..., 1].astype(np.float32)


def distort_maps(K_pinhole: np.ndarray, lens: Lens, K_raw: np.ndarray,
                 size_raw: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Maps (map_x, map_y), each (H_raw, W_raw) float32: the pinhole-image pixel coordinates
    (intrinsics K_pinhole) that each pixel of the distorted raw image (K_raw, lens, size_raw)
    samples. Pixels where the lens is not invertible get -1e6 (outside any image, so 0)."""
    xy = undistort_points(_from_pixels(pixel_centres(size_raw), K_raw), lens)
    uv = np.nan_to_num(_to_pixels(xy, K_pinhole), nan=_OUTSIDE, posinf=_OUTSIDE, neginf=_OUTSIDE)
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
    """(H, W) bool: True where the map samples inside the source image of size (W, H): within
    the rectangle of its pixel centres, [0, W - 1] x [0, H - 1], so every bilinear tap is a
    source pixel and the output pixel owes nothing to the zero border. (:func:`choose_pinhole`
    fits the same rectangle.) Pixels the maps mark outside the lens's domain are False."""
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
    image (no empty border, the raw image's rim is cropped): :func:`sampled_inside` of
    :func:`undistort_maps` is True everywhere. 1: the smallest at which every raw pixel
    centre lands inside the output's (empty corners). In between, the focal length is
    interpolated linearly (as OpenCV's ``fisheye.estimateNewCameraMatrixForUndistortRectify``).

    "Inside" is one rule for both images, the one :func:`sampled_inside` uses: the rectangle of
    pixel centres, [0, W - 1] x [0, H - 1]. The undistorted raw outline (that rectangle's border,
    4 samples per pixel) is a star-shaped region around the axis; the output's centre rectangle,
    half-size ((W_out - 1) / 2, (H_out - 1) / 2) / f, contains a boundary point b exactly when
    f < g(b) = min((W_out - 1) / 2|b_x|, (H_out - 1) / 2|b_y|), so the crop focal is max g and
    the fit-all focal is min g (each with a 1e-5 margin for the sampling of a curved outline;
    the crop focal is then checked, and grown by 1e-4 steps if needed, on the output's border
    pixels themselves).

    Where part of the raw outline lies beyond the lens's one-to-one domain (the distortion folds
    back before the rim, or a fisheye sees beyond 90 degrees there), balance 0 crops inside the
    domain (the fold circle is part of the boundary); balance > 0 raises :class:`LensError`,
    since no pinhole can keep raw pixels the lens model cannot undistort.
    """
    if not 0.0 <= balance <= 1.0:
        raise ValueError(f"balance must be in [0, 1], got {balance}")
    w, h = size_raw
    w_out, h_out = size_out or size_raw
    b = undistort_points(_from_pixels(_centre_outline(size_raw), K_raw), lens)
    lost = ~np.isfinite(b).all(axis=1)
    if lost.any():
        if balance > 0:
            r = monotonic_radius(lens)
            why = (f"the distortion folds back at normalised radius {r:.4g}, before the rim" if np.isfinite(r)
                   else "the rim sees at or beyond 90 degrees")
            raise LensError(
                f"lens {lens.to_dict()}: {int(lost.sum())} of {lost.size} points of the {w}x{h} raw image's "
                f"outline cannot be undistorted ({why}), so no pinhole keeps every raw pixel (balance "
                f"{balance:g}); use balance 0 (crop inside the lens's domain) or a calibration valid up to "
                "the image corners")
        b = np.concatenate([b[~lost], _fold_circle(K_raw, lens, size_raw)])
        if not len(b):
            raise LensError(f"lens {lens.to_dict()}: no point of the image outline can be undistorted")
    with np.errstate(divide="ignore"):
        g = np.minimum((w_out - 1) / 2 / np.abs(b[:, 0]), (h_out - 1) / 2 / np.abs(b[:, 1]))
    margin = 0.0 if lens.is_pinhole else _FOCAL_MARGIN   # a pinhole's outline is straight: exact
    f_crop, f_all = float(g.max()) * (1 + margin), float(g.min()) * (1 - margin)
    if not lens.is_pinhole:
        f_crop = _grow_until_sampled_inside(f_crop, K_raw, lens, size_raw, (w_out, h_out))
    f = (1 - balance) * f_crop + balance * f_all
    return _centred_K(f, (w_out, h_out))


def _centred_K(f: float, size: tuple[int, int]) -> np.ndarray:
    w, h = size
    return np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])


def _grow_until_sampled_inside(f: float, K_raw: np.ndarray, lens: Lens, size_raw: tuple[int, int],
                               size_out: tuple[int, int]) -> float:
    """The crop focal length, made exact for the output's border pixels: where the rectangle's
    corner touches the outline, max g has a kink and the sampled outline misses it by up to
    ~1e-3 relative. Grow f in steps of 1e-4 until every border pixel centre samples inside
    (tested on float32 coordinates, as the maps hold them)."""
    border = _centre_outline(size_out, samples_per_pixel=1)
    w, h = size_raw
    for _ in range(1000):
        xy = _from_pixels(border, _centred_K(f, size_out))
        uv = _to_pixels(distort_points(xy, lens), K_raw).astype(np.float32)
        if (in_domain(xy, lens) & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1)
                & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)).all():
            return f
        f *= 1 + 1e-4
    raise LensError(f"lens {lens.to_dict()}: found no pinhole whose every pixel sees the raw image")


def _centre_outline(size: tuple[int, int], samples_per_pixel: int = _OUTLINE_SAMPLES_PER_PIXEL) -> np.ndarray:
    """(N, 2) pixel coordinates along the border of the pixel-centre rectangle [0, W-1] x [0, H-1]."""
    w, h = size
    n = samples_per_pixel
    us, vs = np.linspace(0, w - 1, n * (w - 1) + 1), np.linspace(0, h - 1, n * (h - 1) + 1)
    return np.concatenate([
        np.stack([us, np.zeros_like(us)], 1), np.stack([us, np.full_like(us, h - 1.0)], 1),
        np.stack([np.zeros_like(vs), vs], 1), np.stack([np.full_like(vs, w - 1.0), vs], 1)])


def _fold_circle(K_raw: np.ndarray, lens: Lens, size_raw: tuple[int, int]) -> np.ndarray:
    """(N, 2) undistorted points just inside :func:`monotonic_radius` whose raw pixel lies inside
    the raw centre rectangle: the part of the domain's boundary that runs through the image."""
    r = monotonic_radius(lens)
    if not np.isfinite(r):
        return np.zeros((0, 2))
    w, h = size_raw
    phi = np.linspace(0.0, 2 * np.pi, _OUTLINE_SAMPLES_PER_PIXEL * 2 * (w + h), endpoint=False)
    xy = (r * (1 - 1e-9)) * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    uv = _to_pixels(distort_points(xy, lens), K_raw)
    keep = (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    return xy[keep]
