"""The endoscope's co-located spotlight, for a light-aware photometric loss (issue 10).

Photometric constancy (the warped source equals the target) fails under the endoscope's own
light: a point 20 mm away is four times brighter than at 40 mm, and the spot's beam fades
towards its rim. The model here predicts the change of a surface point's brightness between two
frames, so the loss can compare like with like:

    I = rho(x) * S(angle between the ray and the optical axis) * cos(incidence) / r^2 * exposure * gain

for a diffuse surface of albedo rho, and the factor that maps the source's linear intensity of a
point to the target's is  E_t / E_s  with  E = S(angle) * cos(incidence) / r^2  in each camera
(``irradiance_ratio``). The albedo and the spot's intensity cancel.

Assumptions (each one breaks on real data to some degree; docs/light.md):
- Lambertian (diffuse) surface: the radiance leaving a point is the same in every direction.
  Specular highlights move with the camera and are not modelled; the saturation mask drops the
  clipped ones only.
- The light sits at the camera centre and points along +z (the optical axis), as in the
  renderer (sim/render.py). Then nothing the camera sees is in shadow, and the light direction
  at a point is minus its viewing ray.
- Single bounce: no inter-reflection inside the lumen (Mitsuba's `direct` integrator renders
  exactly this).
- The camera's response is known: meta.json's per-frame "exposures" (the auto-exposure) are
  divided out (``compensate``'s ``exposure_ratio``), its tone curve ("tone": a gamma and a soft
  shoulder, docs/design.md "meta.json") is inverted with sRGB (``camera_to_linear``). A per-frame camera
  auto-gain (`[randomize] gain`, recorded in meta.json source.randomization.gain) is absorbed by
  the per-pair gain of ``compensate`` when it is on. Vignetting is not modelled.
- Normals come from the target depth (finite differences of back-projected neighbours), so they
  are as good as that depth; the grazing mask drops where they are unreliable.

The spot profile S is Mitsuba 3's (src/emitters/spot.cpp, falloff_curve): 1 inside the beam
width, falling linearly in angle to 0 at the cutoff angle, 0 beyond. ``LearnedSpotProfile`` is a
monotone, piecewise-linear S fitted with the networks where the beam is unknown (real data).

Angles are in radians everywhere in this module; ``SpotLight.from_meta`` converts meta.json's
degrees. Conventions as train.geometry: OpenCV axes, z-depth, T_s_t maps target points to the
source frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from endosim import EndosimError
from endosim.format import tone_params
from train.geometry import backproject, transform_points, warp
from train.memo import Memo, memoised

__all__ = [
    "srgb_to_linear", "linear_to_srgb", "tone_to_linear", "linear_to_tone", "camera_to_linear",
    "linear_to_camera", "spot_profile", "SpotLight", "LearnedSpotProfile",
    "surface_normals", "LightTerms", "light_terms", "irradiance_ratio", "Compensation",
    "least_squares_gain", "compensate",
]

# Squared-length floor under the square roots of vector norms: keeps the gradient of |x| finite
# at x = 0 (a ray exactly on the optical axis), far below any real squared length (mm^2 or
# depth_scale^2 units, pixel offsets of 1e-3 at least).
_NORM_EPS = 1e-12


# --------------------------------------------------------------------------------------------
# sRGB transfer curve, IEC 61966-2-1:1999 (the curve sim.generate.srgb_encode writes with)

def srgb_to_linear(x: torch.Tensor) -> torch.Tensor:
    """Decode sRGB-encoded values in [0, 1] to linear light (IEC 61966-2-1:1999).

    ``x / 12.92`` for x <= 0.04045, else ``((x + 0.055) / 1.055) ** 2.4``. Any shape.
    """
    # clamp inside the power: its branch is evaluated everywhere by torch.where
    curve = ((x.clamp(min=0.04045) + 0.055) / 1.055) ** 2.4
    return torch.where(x <= 0.04045, x / 12.92, curve)


def linear_to_srgb(x: torch.Tensor) -> torch.Tensor:
    """Encode linear light to sRGB (IEC 61966-2-1:1999), clipped to [0, 1] first as the
    sensor does. ``12.92 x`` for x <= 0.0031308, else ``1.055 x^(1/2.4) - 0.055``. Any shape."""
    x = x.clamp(0.0, 1.0)
    # the clamp keeps the unused branch's infinite slope of x^(1/2.4) at 0 out of the gradient
    curve = 1.055 * x.clamp(min=0.0031308) ** (1 / 2.4) - 0.055
    return torch.where(x <= 0.0031308, 12.92 * x, curve)


# --------------------------------------------------------------------------------------------
# The camera's tone curve (docs/design.md, meta.json "tone"; sim.sensor.tone_curve writes it)

def _per_item(v, like: torch.Tensor):
    """A float, or a (B,) tensor shaped to broadcast over a (B, ...) tensor."""
    if torch.is_tensor(v):
        return v.to(like).reshape(-1, *([1] * (like.ndim - 1)))
    return torch.tensor(float(v), dtype=like.dtype, device=like.device)


def _identity(knee, gamma) -> bool:
    """No tone curve at all (plain floats 1, 1): the curve functions return their input as is."""
    return not torch.is_tensor(knee) and not torch.is_tensor(gamma) and knee == 1 and gamma == 1


def linear_to_tone(x: torch.Tensor, knee=1.0, gamma=1.0) -> torch.Tensor:
    """The tone curve: u = max(x, 0)^gamma, then u below the knee and
    knee + (1 - knee)(1 - exp(-(u - knee) / (1 - knee))) above. knee, gamma: floats or (B,)
    tensors (one sequence's curve per batch item); knee 1 and gamma 1: x unchanged."""
    if _identity(knee, gamma):
        return x
    k, g = _per_item(knee, x), _per_item(gamma, x)
    u = x.clamp(min=1e-12) ** g
    w = (1 - k).clamp(min=1e-6)
    above = k + w * -torch.expm1(-(u - k).clamp(min=0) / w)
    return torch.where((u > k) & (k < 1), above, u)


def tone_to_linear(y: torch.Tensor, knee=1.0, gamma=1.0) -> torch.Tensor:
    """Inverse of linear_to_tone: u = knee - (1 - knee) ln(1 - (y - knee) / (1 - knee)) above the
    knee (y -> 1 is clipped: the log is floored at ln 1e-6, a finite stand-in for "unknown",
    which the saturation mask drops anyway), else u = y; x = u^(1/gamma)."""
    if _identity(knee, gamma):
        return y
    k, g = _per_item(knee, y), _per_item(gamma, y)
    w = (1 - k).clamp(min=1e-6)
    above = k - w * torch.log((1 - (y - k) / w).clamp(min=1e-6))
    u = torch.where((y > k) & (k < 1), above, y)
    return u.clamp(min=1e-12) ** (1 / g)


def camera_to_linear(v: torch.Tensor, knee=1.0, gamma=1.0) -> torch.Tensor:
    """A stored value in [0, 1] (8-bit / 255) -> the exposed linear signal: sRGB decoded, then
    the tone curve inverted. Without a tone curve (knee 1, gamma 1) it is srgb_to_linear."""
    return tone_to_linear(srgb_to_linear(v), knee, gamma)


def linear_to_camera(x: torch.Tensor, knee=1.0, gamma=1.0) -> torch.Tensor:
    """Inverse of camera_to_linear: the tone curve, then sRGB (clipped to [0, 1])."""
    return linear_to_srgb(linear_to_tone(x, knee, gamma))


# --------------------------------------------------------------------------------------------
# Spot profiles

def spot_profile(angle: torch.Tensor, cutoff, beam_width) -> torch.Tensor:
    """Mitsuba 3's spot fall-off S(angle): 1 for angle <= beam_width, linear in angle down to 0
    at cutoff, 0 beyond (src/emitters/spot.cpp, falloff_curve).

    Args:
        angle: (B, 1, H, W) (or any shape with the batch first) angle to the optical axis, rad.
        cutoff, beam_width: radians, floats or (B,) tensors (one light per batch item),
            0 < beam_width <= cutoff. beam_width == cutoff is a hard-edged cone.
    Returns:
        tensor shaped like angle, in [0, 1]; piecewise linear, so differentiable almost
        everywhere in angle (zero slope inside the beam and beyond the cutoff).
    """
    def per_item(v):
        if torch.is_tensor(v) and v.ndim == 1:
            return v.to(angle).reshape(-1, *([1] * (angle.ndim - 1)))
        return v
    cutoff, beam_width = per_item(cutoff), per_item(beam_width)
    width = cutoff - beam_width
    if torch.is_tensor(width):
        width = width.clamp(min=1e-9)
    else:
        width = max(width, 1e-9)                 # a hard edge: 1 up to the cutoff, then 0
    ramp = ((cutoff - angle) / width).clamp(0.0, 1.0)
    return ramp


@dataclass(frozen=True)
class SpotLight:
    """A spotlight at the camera centre along +z with Mitsuba's profile (``spot_profile``).

    cutoff, beam_width: half-angles in RADIANS (meta.json stores degrees: use from_meta or
    from_degrees); floats, or (B,) tensors for a batch whose items come from sequences with
    different beams (``from_batch``). mode "flat": no light model at all, every ratio is exactly 1
    (a flat-lit render, where the wall emits its own albedo).
    """
    cutoff: float | torch.Tensor = math.radians(70.0)
    beam_width: float | torch.Tensor = math.radians(45.0)
    mode: str = "spot"

    def __post_init__(self):
        if self.mode not in ("spot", "flat"):
            raise EndosimError(f"light mode must be 'spot' or 'flat', got '{self.mode}'")
        if self.mode == "spot" and not torch.is_tensor(self.cutoff):
            if not 0 < self.beam_width <= self.cutoff < math.pi / 2:
                raise EndosimError(f"a spot needs 0 < beam_width <= cutoff < pi/2 (radians), got "
                                   f"beam_width {self.beam_width}, cutoff {self.cutoff}")

    @property
    def flat(self) -> bool:
        return self.mode == "flat"

    @classmethod
    def from_degrees(cls, cutoff_deg: float, beam_width_deg: float) -> "SpotLight":
        return cls(math.radians(cutoff_deg), math.radians(beam_width_deg))

    @classmethod
    def from_meta(cls, light: dict | None, allow_flat: bool = True) -> "SpotLight":
        """From a sequence's meta.json "light" (mode, cutoff_deg, beam_width_deg). mode "flat"
        gives the flat light (ratio 1) unless allow_flat is False; anything else is refused."""
        if not isinstance(light, dict) or "mode" not in light:
            raise EndosimError("the data has no light description (meta.json 'light' with a 'mode')")
        mode = light["mode"]
        if mode == "flat":
            if not allow_flat:
                raise EndosimError("the data is flat-lit (meta.json light.mode 'flat'): no spotlight to model")
            return cls(mode="flat")
        if mode != "spot":
            raise EndosimError(f"cannot model light mode '{mode}': only 'spot' (or 'flat') is known")
        missing = [k for k in ("cutoff_deg", "beam_width_deg") if k not in light]
        if missing:
            raise EndosimError(f"meta.json light lacks {', '.join(missing)}")
        return cls.from_degrees(float(light["cutoff_deg"]), float(light["beam_width_deg"]))

    @classmethod
    def from_batch(cls, batch: dict) -> "SpotLight":
        """From a TripletDataset(light=True) batch: its light_cutoff, light_beam_width (B,) rad."""
        if "light_cutoff" not in batch:
            raise EndosimError("the batch carries no light (build the TripletDataset with light=True)")
        return cls(batch["light_cutoff"], batch["light_beam_width"])

    def profile(self, angle: torch.Tensor) -> torch.Tensor:
        """S(angle) (B, 1, H, W) for angles (B, 1, H, W) in radians; ones when flat."""
        if self.flat:
            return torch.ones_like(angle)
        return spot_profile(angle, self.cutoff, self.beam_width)


class LearnedSpotProfile(nn.Module):
    """A monotone spot profile S(angle), fitted jointly with the networks (``--light learned``).

    Piecewise linear in angle between ``bins + 1`` knots evenly spaced on [0, max_angle] rad,
    constant beyond. The knot values are ``S_0 = 1`` (normalised on the axis: the loss sees
    only ratios S_t / S_s, so the scale is not observable) and
    ``S_k = exp(-sum_{i<k} softplus(p_i))``: positive, non-increasing, any shape. Initialised
    flat: p_i = init_logit gives S(max_angle) = exp(-bins * softplus(init_logit)) ~ 0.96 at the
    defaults; Adam's steps do not scale with softplus's small slope there, so it still moves.

    The default 5-degree knots follow a beam edge anywhere to within 5 % (Mitsuba's kink at the
    beam width lies between two knots). Parameters: ``logits`` (bins,), in the state_dict.
    """

    def __init__(self, bins: int = 16, max_angle: float = math.radians(80.0), init_logit: float = -6.0):
        super().__init__()
        if bins < 1 or not 0 < max_angle < math.pi:
            raise EndosimError(f"LearnedSpotProfile needs bins >= 1 and 0 < max_angle < pi, got {bins}, {max_angle}")
        self.bins, self.max_angle = bins, max_angle
        self.logits = nn.Parameter(torch.full((bins,), float(init_logit)))

    flat = False

    def knots(self) -> torch.Tensor:
        """(bins + 1,) profile values at the knots, the first exactly 1."""
        decay = torch.cumsum(F.softplus(self.logits), 0)
        return torch.cat([torch.ones_like(decay[:1]), torch.exp(-decay)])

    def profile(self, angle: torch.Tensor) -> torch.Tensor:
        """S(angle), shaped like angle (radians); linear interpolation between the knots."""
        values = self.knots().to(angle.dtype)
        x = (angle / self.max_angle * self.bins).clamp(0, self.bins)
        i = x.detach().floor().clamp(max=self.bins - 1).long()
        frac = x - i.to(x.dtype)
        return values[i] * (1 - frac) + values[i + 1] * frac


# --------------------------------------------------------------------------------------------
# Geometry of the light: normals, irradiance in both cameras

def surface_normals(points: torch.Tensor, valid: torch.Tensor | None = None
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit normals of a back-projected depth map, facing the camera.

    Central differences of the neighbours' 3D points (one-sided at the image border) give two
    tangents; their cross product is the normal, flipped where needed so that it points towards
    the camera (n . X < 0).

    Args:
        points: (B, 3, H, W) camera-frame points (train.geometry.backproject).
        valid: optional (B, 1, H, W) bool, where the depth is defined.
    Returns:
        normals: (B, 3, H, W) unit vectors.
        ok: (B, 1, H, W) bool: the pixel and the four neighbours the differences used are valid.
    """
    pad = F.pad(points, (1, 1, 1, 1), mode="replicate")
    du = pad[..., 1:-1, 2:] - pad[..., 1:-1, :-2]          # X(u+1) - X(u-1), one-sided at borders
    dv = pad[..., 2:, 1:-1] - pad[..., :-2, 1:-1]
    n = torch.cross(du, dv, dim=1)
    n = n / torch.sqrt((n * n).sum(1, keepdim=True) + _NORM_EPS)
    facing = (n * points).sum(1, keepdim=True) < 0
    n = torch.where(facing, n, -n)
    if valid is None:
        ok = torch.ones_like(points[:, :1], dtype=torch.bool)
    else:
        v = F.pad(valid.float(), (1, 1, 1, 1), mode="replicate")
        ok = (v[..., 1:-1, 1:-1] * v[..., 1:-1, 2:] * v[..., 1:-1, :-2]
              * v[..., 2:, 1:-1] * v[..., :-2, 1:-1]) > 0
    return n, ok


def _view(points: torch.Tensor, normals: torch.Tensor):
    """(distance r, cos of incidence, angle to the optical axis) of points lit from the origin."""
    r2 = (points * points).sum(1, keepdim=True)
    r = torch.sqrt(r2 + _NORM_EPS)
    cos_inc = -(normals * points).sum(1, keepdim=True) / r
    xy = torch.sqrt(points[:, :1] ** 2 + points[:, 1:2] ** 2 + _NORM_EPS)
    angle = torch.atan2(xy, points[:, 2:3])
    return r2, cos_inc, angle


@dataclass(frozen=True)
class LightTerms:
    """What the light model says about every target pixel, all (B, 1, H, W)."""
    ratio: torch.Tensor       # E_t / E_s (0 where not ok)
    cos_t: torch.Tensor       # cos of incidence in the target camera
    cos_s: torch.Tensor       # ... and in the source camera
    profile_t: torch.Tensor   # S(angle) in the target camera
    profile_s: torch.Tensor   # ... and in the source camera
    normals_ok: torch.Tensor  # bool: depth defined at the pixel and its difference neighbours


def _target_light(depth_tgt: torch.Tensor, K: torch.Tensor, light, eps: float):
    """The target camera's side of light_terms: points, normals, normals_ok, cos, S and E."""
    X_t = backproject(depth_tgt, K)
    n_t, ok = surface_normals(X_t, depth_tgt > 0)
    r2_t, cos_t, ang_t = _view(X_t, n_t)
    S_t = light.profile(ang_t)
    return X_t, n_t, ok, cos_t, S_t, S_t * cos_t.clamp(min=0) / r2_t.clamp(min=eps)


def light_terms(depth_tgt: torch.Tensor, T_s_t: torch.Tensor, K: torch.Tensor, light,
                eps: float = 1e-6, memo: Memo | None = None) -> LightTerms:
    """The irradiance ratio E_t / E_s and its ingredients at every target pixel.

    E = S(angle to the optical axis) * cos(incidence) / r^2 in each camera; the source camera
    sees the same surface point and normal, moved by T_s_t (rotated normal, the point's distance
    and angle in the source frame). See irradiance_ratio. memo: the target side is computed
    once per depth and step (train.memo).
    """
    if getattr(light, "flat", False):
        one = torch.ones_like(depth_tgt)
        ok = torch.ones_like(depth_tgt, dtype=torch.bool)
        return LightTerms(one, one, one, one, one, ok)
    X_t, n_t, ok, cos_t, S_t, E_t = memoised(memo, "light target", (depth_tgt, K, light),
                                             lambda: _target_light(depth_tgt, K, light, eps))
    B, _, H, W = X_t.shape
    X_s = transform_points(T_s_t, X_t)
    n_s = (T_s_t[:, :3, :3] @ n_t.reshape(B, 3, H * W)).reshape(B, 3, H, W)
    r2_s, cos_s, ang_s = _view(X_s, n_s)
    S_s = light.profile(ang_s)
    E_s = S_s * cos_s.clamp(min=0) / r2_s.clamp(min=eps)
    # (E_s > 0 is only False where the masks of compensate drop the pixel anyway)
    good = ok & (E_s > 0)
    ratio = torch.where(good, E_t / torch.where(good, E_s, torch.ones_like(E_s)), torch.zeros_like(E_t))
    return LightTerms(ratio, cos_t, cos_s, S_t, S_s, ok)


def irradiance_ratio(depth_tgt: torch.Tensor, T_s_t: torch.Tensor, K: torch.Tensor, light
                     ) -> torch.Tensor:
    """Factor E_t / E_s that maps the warped source's LINEAR intensity to the target's.

    Per target pixel: E_t = S(a_t) cos(i_t) / r_t^2 with the target ray's angle a_t to the
    optical axis, the incidence angle i_t between the light direction (towards the camera centre)
    and the normal from the target depth, and the distance r_t; E_s the same for the same point
    and normal expressed in the source camera. Differentiable in depth and pose (and in a learned
    profile's parameters).

    Args:
        depth_tgt: (B, 1, H, W) target z-depth, 0 where undefined.
        T_s_t: (B, 4, 4) target points -> source frame.
        K: (B, 3, 3) intrinsics (shared by both frames).
        light: a SpotLight (mode flat: exactly 1 everywhere) or LearnedSpotProfile.
    Returns:
        (B, 1, H, W) ratio; 0 where undefined (no depth, or the source sees no light there).
    """
    return light_terms(depth_tgt, T_s_t, K, light).ratio


# --------------------------------------------------------------------------------------------
# Compensating a warped source

@dataclass(frozen=True)
class Compensation:
    """How the light-aware photometric terms treat the warped source (``compensate``).

    light: SpotLight or LearnedSpotProfile. gain: fit a per-pair gain (auto-gain drift, and
    any model error common to the whole image). saturation: an 8-bit sRGB value at or above this
    in the target or any source tap is clipped, its linear value unknown (0.98 ~ 250/255).
    min_cos: grazing incidence below this cosine in either camera (there the normal from depth
    differences is unreliable, and a small normal error is a large relative ratio error).
    min_profile: the spot's profile below this in either camera counts as outside the beam.
    tone_knee, tone_gamma: the data's tone curve (meta.json "tone"; floats or (B,) tensors,
    TripletDataset's tone_knee / tone_gamma), inverted to get linear light; 1, 1: plain sRGB.
    """
    light: object
    gain: bool = True
    saturation: float = 0.98
    min_cos: float = 0.1
    min_profile: float = 0.02
    tone_knee: float | torch.Tensor = 1.0
    tone_gamma: float | torch.Tensor = 1.0

    @classmethod
    def for_meta(cls, light, meta: dict, **kwargs) -> "Compensation":
        """For frames of one sequence: its tone curve from meta.json ("tone"; none: sRGB only)."""
        knee, gamma = tone_params(meta)
        return cls(light, tone_knee=knee, tone_gamma=gamma, **kwargs)


def least_squares_gain(target: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Closed-form g = argmin sum_mask (target - g pred)^2 = sum(t p) / sum(p p), per batch item,
    over all channels of the masked pixels -> (B, 1, 1, 1); 1 where the mask is empty.

    Args:
        target, pred: (B, C, H, W) linear intensities.
        mask: (B, 1, H, W) bool.
    """
    m = mask.to(pred.dtype)
    num = (m * target * pred).sum(dim=(1, 2, 3), keepdim=True)
    den = (m * pred * pred).sum(dim=(1, 2, 3), keepdim=True)
    return torch.where(den > 0, num / den.clamp(min=1e-12), torch.ones_like(den))


def compensate(target: torch.Tensor, src: torch.Tensor, depth_tgt: torch.Tensor,
               T_s_t: torch.Tensor, K: torch.Tensor, comp: Compensation,
               exposure_ratio: torch.Tensor | None = None, memo: Memo | None = None
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """Warp the source into the target view and relight it as the target camera sees it.

    The warped source is decoded to linear (camera_to_linear: sRGB, then the tone curve of
    comp), multiplied by exposure_ratio (the target's exposure over the source's, (B,): meta.json
    "exposures"; None: 1) and by irradiance_ratio (and, with
    comp.gain, by the least-squares gain to the target over the valid pixels, DETACHED: a
    per-step nuisance estimate like the automask, so the networks cannot lower the loss by
    steering what enters its sums), and encoded back to sRGB. The comparison then happens in
    sRGB like the light-unaware terms, so photometric_error's SSIM constants (made for [0, 1]
    values), the automask's identity errors and the loss weights keep their meaning; linear
    light would squash the dark half of the image into a few percent of the range.

    Args:
        target: (B, C, H, W) target image, sRGB in [0, 1] (un-augmented: the model needs the
            camera's values).
        src: (B, C, H, W) source image, likewise.
        depth_tgt, T_s_t, K: as train.geometry.warp.
        comp: Compensation.
        exposure_ratio: (B,) e_t / e_s, or None (the same exposure).
        memo: what depends on the target, a source or a depth alone is computed once per step
            (train.memo); the numbers are the same without it.
    Returns:
        warped: (B, C, H, W) compensated warped source, as stored (tone curve and sRGB) in [0, 1].
        valid: (B, 1, H, W) bool: warp's valid, no saturated value in the target or the source
            taps, incidence not grazing in either camera, inside the beam in both cameras, and
            normals defined.
    """
    C = src.shape[1]
    with_saturation = memoised(memo, "source and its saturation", (src, comp), lambda: torch.cat(
        [src, (src.amax(1, keepdim=True) >= comp.saturation).to(src.dtype)], 1))
    warped, valid = warp(with_saturation, depth_tgt, T_s_t, K)
    warped, sat_taps = warped[:, :C], warped[:, C:]
    if comp.light is None or getattr(comp.light, "flat", False):
        lt = None
        ratio = torch.ones_like(depth_tgt)
    else:
        lt = light_terms(depth_tgt, T_s_t, K, comp.light, memo=memo)
        ratio = lt.ratio
    unsaturated = memoised(memo, "target unsaturated", (target, comp),
                           lambda: target.amax(1, keepdim=True) < comp.saturation)
    valid = valid & (sat_taps <= 0) & unsaturated
    if lt is not None:
        valid = (valid & lt.normals_ok & (lt.cos_t >= comp.min_cos) & (lt.cos_s >= comp.min_cos)
                 & (lt.profile_t >= comp.min_profile) & (lt.profile_s >= comp.min_profile))
    knee, gamma = comp.tone_knee, comp.tone_gamma
    relit = camera_to_linear(warped, knee, gamma) * ratio
    if exposure_ratio is not None:
        relit = relit * _per_item(exposure_ratio, relit)
    if comp.gain:
        linear = memoised(memo, "target linear", (target, comp), lambda: camera_to_linear(target, knee, gamma))
        relit = relit * least_squares_gain(linear, relit, valid).detach()
    return linear_to_camera(relit, knee, gamma), valid
