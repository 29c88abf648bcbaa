"""Procedural mucosa albedo: mottled reddish base, fine granular pits and a vessel network,
softened by light scattered under the surface.

The texture is periodic in both directions (it is built from filtered white noise in the
Fourier domain), so it wraps around the circumference without a seam. Feature sizes are set in
millimetres and converted with the texel size of the surface it is mapped onto.

Translucency (`scatter_mm`) is a texture-space diffusion approximation: light that enters the
mucosa leaves it a scattering length away, further for red than for green and blue, so the
outgoing radiance is the irradiance times the albedo blurred per channel by that length. The
irradiance of the co-located spot varies over tens of millimetres (r^2, the beam, the folds'
cosine), the albedo's pits and vessels over fractions of one, so blurring the albedo alone is
the approximation's only error. Mitsuba's `direct` integrator then shades it as any diffuse
albedo, and depth, poses and the light model (E = S cos / r^2) stay exact.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from endosim.config import TextureConfig

__all__ = ["smooth_noise", "make_albedo", "line_halfwidth", "subsurface_blur"]


def smooth_noise(rng: np.random.Generator, shape: tuple[int, int],
                 size_px: tuple[float, float]) -> np.ndarray:
    """Periodic Gaussian random field, zero mean, unit std; features about size_px (rows, cols)."""
    return _smooth(rng.standard_normal(shape, dtype=np.float32), size_px)   # float32: half the FFT time


def _smooth(white: np.ndarray, size_px: tuple[float, float]) -> np.ndarray:
    """smooth_noise of a drawn white-noise field."""
    shape = white.shape
    fy = (np.fft.fftfreq(shape[0]) * size_px[0]).astype(np.float32)[:, None]
    fx = (np.fft.rfftfreq(shape[1]) * size_px[1]).astype(np.float32)[None, :]
    field = np.fft.irfft2(np.fft.rfft2(white) * np.exp(-2.0 * (fx ** 2 + fy ** 2)), s=shape)
    return (field - field.mean()) / (field.std() + 1e-12)


def make_albedo(cfg: TextureConfig, rng: np.random.Generator,
                texel_mm: tuple[float, float] = (0.2, 0.2)) -> np.ndarray:
    """(height, width, 3) float32 linear-RGB albedo in (0, 1).

    Rows run around the circumference (v), columns along the centreline (u); texel_mm is the
    size of one texel (along rows, along columns) on the surface, so that features come out
    round and of the sizes below in millimetres (times cfg.feature_scale).
    """
    shape = (cfg.height, cfg.width)
    # Feature sizes (mm) of the six fields, in the order their white noise is drawn from rng:
    # blotches, pits, vessels (below). The noise is drawn first, in that order, and the fields
    # are filtered in two threads (numpy's FFT releases the GIL): the same bits, ~half the time.
    sizes = (14.0, 5.0, 0.9, 0.4, 12.0, 4.0)
    whites = [rng.standard_normal(shape, dtype=np.float32) for _ in sizes]
    # feature_scale 1.0 leaves every size (and bit) as is
    px = [(mm * cfg.feature_scale / texel_mm[0], mm * cfg.feature_scale / texel_mm[1]) for mm in sizes]
    with ThreadPoolExecutor(2) as pool:
        blotch_14, blotch_5, pits_09, pits_04, vessels_12, vessels_4 = pool.map(_smooth, whites, px)
    del whites

    base = np.asarray(cfg.mucosa_rgb, dtype=np.float32)
    # Mottling: blotches of 5-15 mm, redder where darker (more blood under thinner mucosa).
    blotch = 0.65 * blotch_14 + 0.35 * blotch_5
    tint = 1.0 + cfg.mottle * blotch[..., None] * np.array([0.6, 1.2, 1.1], np.float32)
    # Gastric pits / areae gastricae: sub-millimetre granularity, the texture photometric
    # losses lock onto at close range.
    grain = 1.0 + 0.08 * pits_09[..., None] + 0.05 * pits_04[..., None]
    # Vessels: lines along the zero crossings of smooth fields, two calibres, the second half as
    # wide. They absorb green and blue more than red, so they read as dark red-purple.
    vessel = np.zeros(shape, np.float32)
    for field, size_mm, width_mm, weight in ((vessels_12, sizes[4], cfg.vessel_width_mm, 1.0),
                                             (vessels_4, sizes[5], cfg.vessel_width_mm / 2, 0.6)):
        vessel = np.maximum(vessel, weight * np.exp(-(field / line_halfwidth(width_mm, size_mm)) ** 2))
    absorb = 1.0 - cfg.vessels * vessel[..., None] * np.array([0.45, 0.85, 0.75], np.float32)
    albedo = np.clip(base * tint * grain * absorb, 0.02, 0.95).astype(np.float32)
    return subsurface_blur(albedo, cfg.scatter_mm, texel_mm)


def line_halfwidth(width_mm: float, size_mm: float) -> float:
    """The |field| below which a zero-crossing line of a smooth_noise field of feature size
    size_mm is width_mm wide (between its 1/e points).

    Its filter exp(-2 (f s)^2) leaves a directional derivative of std pi / (sqrt(2) s) per unit
    of s, so across a line the field changes by about pi / s per millimetre."""
    return float(width_mm) * np.pi / (2.0 * size_mm)


def subsurface_blur(albedo: np.ndarray, scatter_mm, texel_mm: tuple[float, float]) -> np.ndarray:
    """Each channel of the periodic (H, W, 3) albedo blurred by a Gaussian of std scatter_mm[c]
    millimetres on the surface (0: that channel as it is)."""
    out = albedo.copy()
    fy = np.fft.fftfreq(albedo.shape[0]).astype(np.float32)[:, None]
    fx = np.fft.rfftfreq(albedo.shape[1]).astype(np.float32)[None, :]

    def blur(c: int) -> None:
        sigma = (scatter_mm[c] / texel_mm[0], scatter_mm[c] / texel_mm[1])
        gain = np.exp(-2.0 * np.pi ** 2 * ((fy * sigma[0]) ** 2 + (fx * sigma[1]) ** 2))
        mean = albedo[..., c].mean(dtype=np.float64)   # kept out of the float32 FFT's DC bin
        detail = np.fft.irfft2(np.fft.rfft2(albedo[..., c] - np.float32(mean)) * gain, s=albedo.shape[:2])
        out[..., c] = detail + np.float32(mean)

    channels = [c for c in range(3) if scatter_mm[c] > 0]
    with ThreadPoolExecutor(2) as pool:
        list(pool.map(blur, channels))
    return out
