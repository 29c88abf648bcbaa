"""Procedural stomach: one closed inner surface around a J-shaped centreline.

The lumen is a tube swept along a smooth centreline (fundus dome -> body -> antrum -> pylorus)
with a radius profile, longitudinal folds (rugae) and low-frequency wall undulation, closed by
a dome at each end. The surface is seen from inside, so triangle normals face the lumen.

Angles around the centreline are measured from the greater-curvature side (the outside of the
J), where the rugae are strongest. Everything is in millimetres.
"""

from __future__ import annotations

import numpy as np

from endosim.anatomy_kinds import StomachConfig
from sim.lumen import (
    Lumen,
    clear_of_bend,
    dome_rings,
    ring_counts,
    ring_directions,
    rotation_minimising_frames,
    smoothstep,
    tube_mesh,
)

__all__ = ["make_stomach"]


def _centreline(cfg: StomachConfig, s: np.ndarray, rng: np.random.Generator):
    """Points, unit tangents and curvature vectors of the J curve at arc lengths s in [0, L]."""
    L = cfg.centreline_mm
    bend = np.radians(cfg.bend_deg) * rng.uniform(0.94, 1.06)
    bend_at, bend_len = rng.uniform(0.25, 0.32), rng.uniform(0.55, 0.65)
    # Heading turns from straight down (-y) towards +x and up: the body descends, the antrum
    # bends, the pylorus points back up. Integrating the heading gives the planar curve.
    fine = np.linspace(0.0, L, 4001)
    heading = bend * smoothstep((fine / L - bend_at) / bend_len)
    dxy = np.stack([np.sin(heading), -np.cos(heading)], axis=1)
    steps = np.diff(fine)[:, None] * 0.5 * (dxy[1:] + dxy[:-1])
    xy = np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])
    # Out-of-plane twist, zero at both ends, so the subject is not a flat J.
    twist = cfg.twist_mm * rng.uniform(-1.0, 1.0) * np.sin(np.pi * fine / L) \
        + 0.3 * cfg.twist_mm * rng.uniform(-1.0, 1.0) * np.sin(2 * np.pi * fine / L)
    pts = np.column_stack([xy, twist])
    out = np.stack([np.interp(s, fine, pts[:, k]) for k in range(3)], axis=1)
    tan = np.gradient(pts, fine, axis=0)
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    bend = np.gradient(tan, fine, axis=0)                  # curvature vector kappa * n

    def at(a):
        return np.stack([np.interp(s, fine, a[:, k]) for k in range(3)], axis=1)
    tangent = at(tan)
    return out, tangent / np.linalg.norm(tangent, axis=1, keepdims=True), at(bend)


def _radius_profile(cfg: StomachConfig, s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Mean lumen radius at arc lengths s, from the control points, smoothed, per-subject scaled."""
    L = cfg.centreline_mm
    knots = np.array(cfg.radius_profile, dtype=float)
    fine = np.linspace(0.0, L, 2001)
    r = np.interp(fine / L, knots[:, 0], knots[:, 1])
    # Per-subject variation: a global scale and a gentle change of shape along the length.
    r = r * rng.uniform(1 - cfg.radius_jitter, 1 + cfg.radius_jitter) \
        * (1 + 0.5 * cfg.radius_jitter * np.sin(2 * np.pi * fine / L * rng.uniform(0.5, 1.5)
                                                  + rng.uniform(0, 2 * np.pi)))
    sigma = 80                 # samples (4% of L): smooths the knots, no kinks in the wall
    k = np.exp(-0.5 * (np.arange(-3 * sigma, 3 * sigma + 1) / sigma) ** 2)
    r = np.convolve(np.pad(r, 3 * sigma, mode="edge"), k / k.sum(), mode="valid")
    return np.interp(s, fine, r)


def _wall_offset(cfg: StomachConfig, s: np.ndarray, phi: np.ndarray, body_frac: np.ndarray,
                 rng: np.random.Generator) -> np.ndarray:
    """Radial displacement (rings, segments) mm: rugae pull the wall in, noise undulates it."""
    L = cfg.centreline_mm
    S, P = s[:, None], phi[None, :]
    # Rugae: ridges at wandering angles, running along the body, fading in and out over
    # rugae_span, strongest on the greater curvature (phi = 0).
    k = max(cfg.rugae_count, 0)
    folds = np.zeros((len(s), len(phi)))
    width = 0.3 * np.pi / max(k, 1)
    for base in np.linspace(0, 2 * np.pi, k, endpoint=False) + rng.uniform(0, 2 * np.pi):
        wander = 0.25 * (2 * np.pi / max(k, 1)) * np.sin(2 * np.pi * S / rng.uniform(60, 140)
                                                         + rng.uniform(0, 2 * np.pi))
        d = np.angle(np.exp(1j * (P - base - wander)))
        folds += rng.uniform(0.6, 1.0) * np.exp(-0.5 * (d / width) ** 2)
    a, b = cfg.rugae_span
    ramp = 0.08
    envelope = smoothstep((body_frac - a) / ramp) * smoothstep((b - body_frac) / ramp)
    side = 0.35 + 0.65 * (0.5 + 0.5 * np.cos(P))
    rugae = cfg.rugae_height_mm * folds * envelope[:, None] * side
    # Low-frequency undulation: a few smooth modes, periodic in phi, peak amplitude noise_mm.
    noise = np.zeros_like(folds)
    amps = rng.uniform(0.3, 1.0, 8)
    for amp in amps:
        m = rng.integers(0, 4)
        wavelength = rng.uniform(0.15, 0.6) * L
        noise += amp * np.cos(m * P + 2 * np.pi * S / wavelength + rng.uniform(0, 2 * np.pi))
    noise *= cfg.noise_mm / amps.sum()
    return noise - rugae


def make_stomach(cfg: StomachConfig, rng: np.random.Generator) -> Lumen:
    """Build the lumen surface of one subject; the same rng state gives the same stomach.
    Its normal frames point to the greater curvature (phi = 0)."""
    L, n_seg = cfg.centreline_mm, cfg.segments
    n_cap, n_body = ring_counts(cfg.rings)
    s_body = np.linspace(0.0, L, n_body)
    radius_body = _radius_profile(cfg, s_body, rng)
    r0, r1 = radius_body[0], radius_body[-1]
    s, shrink = dome_rings(s_body, r0, r1, n_cap)

    # Centreline, continued straight past each end into the domes.
    c_body, t_body, bend = _centreline(cfg, np.clip(s, 0.0, L), rng)
    centres = c_body + np.minimum(s, 0.0)[:, None] * t_body + np.maximum(s - L, 0.0)[:, None] * t_body
    radius = np.interp(np.clip(s, 0.0, L), s_body, radius_body) * shrink

    # Normal of the first frame: in the plane of the J, away from the bend (greater curvature).
    normal, binormal = rotation_minimising_frames(t_body, np.array([-1.0, 0.0, 0.0]))

    phi = np.linspace(0.0, 2 * np.pi, n_seg, endpoint=False)
    body_frac = np.clip(s / L, 0.0, 1.0)
    wall = radius[:, None] + _wall_offset(cfg, s, phi, body_frac, rng) * shrink[:, None]
    wall = np.maximum(wall, 0.3 * radius[:, None])           # folds never close the lumen
    direction = ring_directions(phi, normal, binormal)
    wall = clear_of_bend(wall, direction, bend)
    pole0 = c_body[0] - r0 * t_body[0]
    pole1 = c_body[-1] + r1 * t_body[-1]
    vertices, faces, uv = tube_mesh(centres, direction, wall, pole0, pole1, (s + r0) / (L + r0 + r1))
    return Lumen(vertices=vertices, faces=faces, uv=uv, arc=s + r0,
                 centres=centres, tangent=t_body, normal=normal, binormal=binormal,
                 wall_min=wall.min(axis=1), body=(float(r0), float(r0 + L)))
