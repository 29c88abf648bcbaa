"""The camera behind the renderer: lens, vignetting, auto-gain, noise, tone curve, motion blur (numpy).

What happens to a rendered frame between Mitsuba's linear radiance and the sRGB PNG, in a real
endoscope's order (the effects in brackets only when domain randomisation, sim/randomize.py,
turns them on):

    [lens: the wide pinhole render is distorted into the raw sensor image]
    -> [vignetting] -> exposure -> [shot + read noise (at the sensor)]
    -> [x auto-gain (the camera's processing: it amplifies the noise too)]
    -> tone curve (gamma, then a soft shoulder above tone_knee: `tone_curve`; meta.json "tone") -> clip
    -> [lens: the raw image is undistorted to the output pinhole, meta.json's K]

generate.py then encodes sRGB (which clips to [0, 1]) and blacks out what lies outside the lens
mask. With tone_knee 1 and tone_gamma 1 (flat light) and everything else off, `Sensor.apply` is
`linear * exposure`. Motion blur acts before, in the renderer: a frame is the mean of sub-frame
renders at `subframe_poses`.

Depth never goes through this module: it is cast for the output pinhole at the frame's own
pose, so depth, K and pose stay exact whatever the image went through.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from endosim import lens as lenses
from endosim.config import SceneValueError

__all__ = [
    "vignetting_falloff", "add_noise", "tone_curve", "pose_at", "subframe_poses", "Optics", "make_optics", "Sensor",
]


@functools.lru_cache(maxsize=8)    # one size per sequence: computed once, not per frame
def vignetting_falloff(width: int, height: int, strength: float) -> np.ndarray:
    """(H, W, 1) float32 radial fall-off 1 - strength * r^2, r the distance of each pixel centre
    from the image centre divided by that of the corner pixels' centres (so corners get exactly
    1 - strength). A smooth stand-in for the cos^4 law and the light guide's own fall-off."""
    cx, cy = (width - 1) / 2, (height - 1) / 2
    du, dv = np.arange(width) - cx, np.arange(height) - cy
    r2 = (du[None, :] ** 2 + dv[:, None] ** 2) / max(cx * cx + cy * cy, 1e-12)
    falloff = (1.0 - strength * r2).astype(np.float32)[..., None]
    falloff.flags.writeable = False     # shared by the cache
    return falloff


def add_noise(signal: np.ndarray, shot: float, read: float, rng: np.random.Generator) -> np.ndarray:
    """Signal-dependent sensor noise: signal + sqrt(shot^2 * signal + read^2) * N(0, 1).

    The heteroscedastic Gaussian approximation of Poisson shot noise plus Gaussian read noise
    (Foi et al., "Practical Poissonian-Gaussian noise modeling and fitting for single-image
    raw-data", IEEE TIP 2008; the form used by Brooks et al., "Unprocessing Images for Learned
    Raw Denoising", CVPR 2019). `shot^2` is the variance per unit of signal (1 / full-well
    electrons when signal 1 is a full well), `read` the signal-independent std.
    """
    var = shot * shot * np.maximum(signal, 0) + read * read
    return signal + np.sqrt(var) * rng.standard_normal(signal.shape, dtype=np.float32)


def tone_curve(x: np.ndarray, knee: float, gamma: float = 1.0) -> np.ndarray:
    """The camera's tone curve (docs/design.md, meta.json "tone"): u = max(x, 0)^gamma (the contrast
    of a scope's processing: gamma > 1 darkens the shadows and saturates the colours), then a
    soft shoulder: u up to the knee, knee + (1 - knee) (1 - exp(-(u - knee) / (1 - knee)))
    above, slope 1 at the knee and never above 1, so a wall lit well over the knee still has
    an 8-bit value below 255 (the mucosa's red channel, its brightest, would clip first
    otherwise). knee 1 and gamma 1: x unchanged."""
    if knee >= 1 and gamma == 1:
        return x
    u = (np.maximum(x, 0) ** np.float32(gamma) if gamma != 1 else np.array(x, np.float32)).astype(np.float32)
    if knee < 1:
        above = u > knee      # the shoulder in float64 (monotone through the knee), where it acts
        w = 1 - knee
        u[above] = knee + w * -np.expm1(-(u[above].astype(np.float64) - knee) / w)
    return u


# --------------------------------------------------------------------------------------------
# Motion blur


def pose_at(poses: np.ndarray, t: float) -> np.ndarray:
    """Camera-to-world pose at a fractional frame index t: rotation interpolated along the
    geodesic between the two nearest frames, translation linearly; outside [0, N-1] the end
    segment is extrapolated. At an integer t it is that frame's pose, bit for bit."""
    from scipy.spatial.transform import Rotation
    n = len(poses)
    if n == 1:
        return np.array(poses[0], float)
    if float(t).is_integer() and 0 <= t <= n - 1:
        return np.array(poses[int(t)], float)
    a = int(np.clip(math.floor(t), 0, n - 2))
    s = t - a
    Pa, Pb = np.asarray(poses[a], float), np.asarray(poses[a + 1], float)
    rel = Rotation.from_matrix(Pa[:3, :3].T @ Pb[:3, :3]).as_rotvec()
    out = np.eye(4)
    out[:3, :3] = Pa[:3, :3] @ Rotation.from_rotvec(s * rel).as_matrix()
    out[:3, 3] = Pa[:3, 3] + s * (Pb[:3, 3] - Pa[:3, 3])
    return out


def subframe_poses(poses: np.ndarray, i: int, shutter: float, subframes: int) -> np.ndarray:
    """(subframes, 4, 4) poses at the middles of `subframes` equal slices of an open shutter of
    `shutter` frame intervals centred on frame i. Centred, so the blurred image is symmetric
    about the frame's own pose, whose depth the frame stores."""
    offsets = shutter * ((np.arange(subframes) + 0.5) / subframes - 0.5)
    return np.stack([pose_at(poses, i + float(o)) for o in offsets])


# --------------------------------------------------------------------------------------------
# Lens


@dataclass(frozen=True)
class Optics:
    """A distorting lens in front of the raw sensor, and the pinholes around it.

    raw: the sensor (K_raw, the lens); out: the centred pinhole the raw image is undistorted to
    (the largest focal length whose every pixel sees the raw image), which meta.json's K and the
    depth are for; render: the wide centred pinhole the renderer draws, covering every raw pixel,
    at least as finely as the raw pixels sample it anywhere on the sensor.
    """
    lens: lenses.Lens
    K_raw: np.ndarray
    size_raw: tuple[int, int]       # (W, H), also the output size
    K_render: np.ndarray
    size_render: tuple[int, int]
    K_out: np.ndarray
    distort_maps: tuple[np.ndarray, np.ndarray]     # render image -> raw image
    undistort_maps: tuple[np.ndarray, np.ndarray]   # raw image -> output image

    def to_dict(self) -> dict:
        w, h = self.size_raw
        rw, rh = self.size_render
        return {"lens": self.lens.to_dict(), "K_raw": self.K_raw.tolist(), "width": w, "height": h,
                "rendered_as": {"K": self.K_render.tolist(), "width": rw, "height": rh}}


def make_optics(K_raw: np.ndarray, size: tuple[int, int], lens: lenses.Lens) -> Optics:
    w, h = size
    rays = lenses.raw_pixel_rays(K_raw, lens, size)
    if not np.isfinite(rays).all():
        raise SceneValueError(f"lens {lens.to_dict()} folds over inside the {w} x {h} sensor (the "
                           "distortion cannot be inverted at its rim): narrow randomize.lens_* or fov_deg")
    K_out = lenses.choose_pinhole(K_raw, lens, size, balance=0.0)
    maps = lenses.undistort_maps(K_raw, lens, K_out, size)
    if not lenses.sampled_inside(*maps, size).all():     # choose_pinhole promises it
        raise SceneValueError(f"lens {lens.to_dict()}: the output pinhole samples outside the raw image")
    # The render must resolve what the raw sensor samples: its pixel spacing (1 / f in
    # normalised coordinates) is at most the smallest spacing of neighbouring raw pixels' rays
    # anywhere on the sensor (f_raw at the centre; more where the lens's local radial or
    # tangential magnification exceeds the centre's). Finer would only cost pixels.
    spacing = min(np.linalg.norm(np.diff(rays[..., :2], axis=1), axis=-1).min(),
                  np.linalg.norm(np.diff(rays[..., :2], axis=0), axis=-1).min())
    f = max(float(K_raw[0, 0]), 1.0 / float(spacing))
    # (W' - 1) / 2 >= f * max|x| + 1: every raw pixel's bilinear taps inside the render
    rw = 2 * math.ceil(f * np.abs(rays[..., 0]).max() + 1) + 1
    rh = 2 * math.ceil(f * np.abs(rays[..., 1]).max() + 1) + 1
    K_render = np.array([[f, 0.0, (rw - 1) / 2], [0.0, f, (rh - 1) / 2], [0.0, 0.0, 1.0]])
    return Optics(lens, np.asarray(K_raw, float), (w, h), K_render, (rw, rh), K_out,
                  lenses.distort_maps(K_render, lens, K_raw, size), maps)


# --------------------------------------------------------------------------------------------
# The whole chain


@dataclass(frozen=True)
class Sensor:
    """Per-frame image effects of one sequence; `apply(linear, i, noise_seed)` -> the
    tone-mapped output image (H, W, 3) float32, before sRGB encoding. It is clipped to [0, 1]
    only where a lens resamples it (the raw image saturates before undistortion); elsewhere
    values above 1 (without a shoulder) or, with noise, below 0 are left to srgb_encode's clip."""
    exposure: float
    gain: tuple[float, ...] | None = None    # per-frame auto-gain, applied after the noise
    vignetting: float = 0.0
    shot_noise: float = 0.0
    read_noise: float = 0.0
    optics: Optics | None = None
    tone_knee: float = 1.0                   # 1: no shoulder (a hard clip at 1, by srgb_encode)
    tone_gamma: float = 1.0                  # 1: no contrast curve

    @classmethod
    def from_drawn(cls, drawn: dict, exposure: float, optics: Optics | None = None,
                   tone: tuple[float, float] = (1.0, 1.0)) -> "Sensor":
        """tone: (knee, gamma) of the tone curve."""
        gain = drawn.get("gain")
        return cls(exposure, tuple(gain) if gain is not None else None, drawn.get("vignetting", 0.0),
                   drawn.get("shot_noise", 0.0), drawn.get("read_noise", 0.0), optics, *tone)

    def apply(self, linear: np.ndarray, i: int, noise_seed: int) -> np.ndarray:
        x = linear
        if self.optics is not None:
            x = lenses.remap(x, *self.optics.distort_maps)
        if self.vignetting:
            h, w = x.shape[:2]
            x = x * vignetting_falloff(w, h, self.vignetting)
        x = x * self.exposure
        if self.shot_noise or self.read_noise:   # at the sensor: its levels do not follow the gain
            x = add_noise(x, self.shot_noise, self.read_noise, np.random.default_rng(noise_seed))
        if self.gain is not None:                # the camera's gain amplifies signal and noise alike
            x = x * np.float32(self.gain[i])
        x = tone_curve(x, self.tone_knee, self.tone_gamma)
        if self.optics is not None:
            x = lenses.remap(np.clip(x, 0.0, 1.0), *self.optics.undistort_maps)
        return x
