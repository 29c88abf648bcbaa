"""Procedural stomach: one closed inner surface around a J-shaped centreline.

The lumen is a tube swept along a smooth centreline (fundus dome -> body -> antrum -> pylorus)
with a radius profile, longitudinal folds (rugae) and low-frequency wall undulation, closed by
a dome at each end. The surface is seen from inside, so triangle normals face the lumen.

Angles around the centreline are measured from the greater-curvature side (the outside of the
J), where the rugae are strongest. Everything is in millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from endosim.config import AnatomyConfig


@dataclass(frozen=True)
class Stomach:
    """The lumen surface and the centreline frames a trajectory is planned in.

    vertices (V, 3) float64 mm, faces (F, 3) int64 (counter-clockwise seen from inside),
    uv (V, 2) in [0, 1] (u along the centreline, v around it). The ring column at angle 2*pi
    duplicates the one at 0 (same positions, v = 1) so the texture has a seam, not a jump.

    arc (R,) arc length of each ring's centre along the centreline, from the fundus pole;
    centres (R, 3), tangent/normal/binormal (R, 3) rotation-minimising frames (normal points
    to the greater curvature), wall_min (R,) the smallest wall radius of each ring.
    """
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    arc: np.ndarray
    centres: np.ndarray
    tangent: np.ndarray
    normal: np.ndarray
    binormal: np.ndarray
    wall_min: np.ndarray
    body: tuple[float, float]   # arc interval of the tube between the two end domes


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _centreline(cfg: AnatomyConfig, s: np.ndarray, rng: np.random.Generator):
    """Points, unit tangents and curvature vectors of the J curve at arc lengths s in [0, L]."""
    L = cfg.centreline_mm
    bend = np.radians(cfg.bend_deg) * rng.uniform(0.94, 1.06)
    bend_at, bend_len = rng.uniform(0.25, 0.32), rng.uniform(0.55, 0.65)
    # Heading turns from straight down (-y) towards +x and up: the body descends, the antrum
    # bends, the pylorus points back up. Integrating the heading gives the planar curve.
    fine = np.linspace(0.0, L, 4001)
    heading = bend * _smoothstep((fine / L - bend_at) / bend_len)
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


def _radius_profile(cfg: AnatomyConfig, s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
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


def _rotation_minimising_frames(tangent: np.ndarray, first_normal: np.ndarray):
    """Normals and binormals transported along the tangents without twisting (double reflection
    would be more exact; projection is enough for a curve sampled this finely)."""
    n = np.empty_like(tangent)
    n[0] = first_normal - first_normal @ tangent[0] * tangent[0]
    n[0] /= np.linalg.norm(n[0])
    for i in range(1, len(tangent)):
        v = n[i - 1] - n[i - 1] @ tangent[i] * tangent[i]
        n[i] = v / np.linalg.norm(v)
    return n, np.cross(tangent, n)


def _wall_offset(cfg: AnatomyConfig, s: np.ndarray, phi: np.ndarray, body_frac: np.ndarray,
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
    envelope = _smoothstep((body_frac - a) / ramp) * _smoothstep((b - body_frac) / ramp)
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


def _clear_of_bend(wall: np.ndarray, direction: np.ndarray, bend: np.ndarray) -> np.ndarray:
    """Pull the inner side of the bend in so that neighbouring rings never cross.

    Ring planes at a bend of radius rho meet on a line rho from the centreline, on the side the
    curve turns to; wall beyond it would fold over itself (inside-out faces). The component of
    the wall towards the centre of curvature is squashed smoothly below 0.85 rho (a * tanh(x/a)),
    which leaves the lesser curvature with a notch like the angular incisure.
    """
    kappa = np.linalg.norm(bend, axis=1)
    towards = np.einsum("rsk,rk->rs", direction, bend / np.maximum(kappa, 1e-12)[:, None])
    inner = np.maximum(wall * towards, 0.0)                      # distance towards the centre
    limit = 0.85 / np.maximum(kappa, 1e-9)[:, None]
    squashed = limit * np.tanh(inner / limit)
    safe = np.maximum(inner, 1e-6)
    scale = np.where(inner > 1e-6, squashed / safe, 1.0)
    return wall * scale


def make_stomach(cfg: AnatomyConfig, rng: np.random.Generator) -> Stomach:
    """Build the lumen surface of one subject; the same rng state gives the same stomach."""
    L, n_seg = cfg.centreline_mm, cfg.segments
    # Arc lengths of the rings: the body tube uniformly, then each end dome closed by
    # rings whose radius falls as a quarter circle (sampled in angle, so the pole is fine).
    n_cap = max(8, cfg.rings // 12)
    n_body = cfg.rings - 2 * n_cap + 2          # its two end rings are where the domes start
    s_body = np.linspace(0.0, L, n_body)
    radius_body = _radius_profile(cfg, s_body, rng)
    r0, r1 = radius_body[0], radius_body[-1]
    ang = np.linspace(0.0, 0.5 * np.pi, n_cap + 1)[1:]        # excludes the pole itself
    s_cap0 = -r0 * np.cos(ang)                                # from near the pole to s = 0
    s_cap1 = L + r1 * np.cos(ang[::-1])
    s = np.concatenate([s_cap0, s_body[1:-1], s_cap1])
    shrink = np.ones_like(s)
    shrink[:n_cap] = np.sin(ang)
    shrink[-n_cap:] = np.sin(ang[::-1])

    # Centreline, continued straight past each end into the domes.
    c_body, t_body, bend = _centreline(cfg, np.clip(s, 0.0, L), rng)
    centres = c_body + np.minimum(s, 0.0)[:, None] * t_body + np.maximum(s - L, 0.0)[:, None] * t_body
    radius = np.interp(np.clip(s, 0.0, L), s_body, radius_body) * shrink

    # Normal of the first frame: in the plane of the J, away from the bend (greater curvature).
    normal, binormal = _rotation_minimising_frames(t_body, np.array([-1.0, 0.0, 0.0]))

    phi = np.linspace(0.0, 2 * np.pi, n_seg, endpoint=False)
    body_frac = np.clip(s / L, 0.0, 1.0)
    wall = radius[:, None] + _wall_offset(cfg, s, phi, body_frac, rng) * shrink[:, None]
    wall = np.maximum(wall, 0.3 * radius[:, None])           # folds never close the lumen
    direction = (np.cos(phi)[None, :, None] * normal[:, None, :]
                 + np.sin(phi)[None, :, None] * binormal[:, None, :])
    wall = _clear_of_bend(wall, direction, bend)
    ring_pts = centres[:, None, :] + wall[..., None] * direction           # (R, S, 3)
    ring_pts = np.concatenate([ring_pts, ring_pts[:, :1]], axis=1)         # seam column

    pole0 = c_body[0] - r0 * t_body[0]
    pole1 = c_body[-1] + r1 * t_body[-1]
    n_rings, n_col = ring_pts.shape[:2]
    vertices = np.concatenate([ring_pts.reshape(-1, 3), pole0[None], pole1[None]])
    u_ring = (s + r0) / (L + r0 + r1)
    uv = np.concatenate([
        np.stack(np.broadcast_arrays(u_ring[:, None], np.arange(n_col)[None, :] / n_seg), -1).reshape(-1, 2),
        [[0.0, 0.5], [1.0, 0.5]]])
    faces = _faces(n_rings, n_col, len(vertices) - 2, len(vertices) - 1)
    return Stomach(vertices=vertices, faces=faces, uv=uv, arc=s + r0,
                   centres=centres, tangent=t_body, normal=normal, binormal=binormal,
                   wall_min=wall.min(axis=1), body=(float(r0), float(r0 + L)))


def _faces(n_rings: int, n_col: int, pole0: int, pole1: int) -> np.ndarray:
    """Triangles of the ring grid plus a fan to each pole, wound to face the lumen.

    Seen from inside the tube, stepping forward along the centreline (next ring) and then
    around (increasing phi) turns clockwise, so each quad (a, b, c, d) is split as (a, c, b),
    (b, c, d) to be counter-clockwise from the lumen side.
    """
    idx = np.arange(n_rings * n_col).reshape(n_rings, n_col)
    a, b = idx[:-1, :-1], idx[:-1, 1:]      # ring i, columns j and j+1
    c, d = idx[1:, :-1], idx[1:, 1:]        # ring i+1
    quads = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3),
                            np.stack([b, c, d], -1).reshape(-1, 3)])
    first, last = idx[0], idx[-1]
    fan0 = np.stack([np.full(n_col - 1, pole0), first[:-1], first[1:]], -1)
    fan1 = np.stack([np.full(n_col - 1, pole1), last[1:], last[:-1]], -1)
    return np.concatenate([quads, fan0, fan1]).astype(np.int64)
