"""Procedural colon: a long, tortuous closed tube from the anal end to the caecum.

The centreline follows a layout of control points through the abdomen (rectum, sigmoid loop,
descending colon, splenic flexure, sagging transverse colon, hepatic flexure, ascending colon,
caecum), each displaced per subject, joined into a polyline and followed by a curve whose
radius of curvature is nowhere below `flexure_mm`, which sets how sharp the flexures are. Around it the wall has:
- three taeniae coli, longitudinal bands 120 degrees apart that pull the wall in slightly and
  wind slowly along the colon;
- haustra between them: in each of the three sectors, semilunar folds at `haustra_spacing_mm`
  intervals (staggered between sectors), each a crescent that is highest midway between two
  taeniae and vanishes at them, arched along the lumen by `fold_arch_mm`; the wall bulges
  outwards between consecutive folds (`haustra_bulge_mm`);
- low-frequency undulation (`noise_mm`).
Haustra and taeniae fade out towards the rectum (where the taeniae spread into a continuous
layer) and the caecum pole (`haustra_span`). The wall is a radius
per ring and angle (no overhangs), neighbouring rings are kept from crossing at the flexures
(sim.lumen.clear_of_bend), and a subject whose tube would come near itself elsewhere (two
loops touching) is drawn again from the same Generator, so every seed gives a valid surface.

Arc length runs from the anal pole (0) to the caecum pole; the endoscope is withdrawn towards
the anus (Lumen.withdrawal = -1) while it looks towards the caecum (+tangent), as in
colonoscopy. The normal at the anal end points anterior (+z) (or to +x if the colon starts
along z); x is the patient's left, y cranial. Everything is in millimetres.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from endosim import EndosimError
from endosim.anatomy_kinds import ColonConfig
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

__all__ = ["make_colon"]

STEP_MM = 0.5            # sampling of the smoothed centreline
REDRAWS = 20             # subjects drawn again at most, when the tube would touch itself
RADIUS_SMOOTH_MM = 20.0  # Gaussian smoothing of the radius profile
GAP_MM = 3.0             # the least wall-to-wall gap between distant parts of the tube


def _samples(length: float) -> int:
    """Samples over `length` at the spacing nearest STEP_MM, ends included."""
    return int(round(length / STEP_MM)) + 1


def _resample(points: np.ndarray):
    """(arc, points) of a dense polyline resampled evenly along its length, both ends kept, at
    the spacing nearest STEP_MM. (Not arange(0, length, STEP_MM): the pursuit's path is a whole
    number of steps long, so whether its last sample was kept flipped with the last bit.)"""
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    t = np.linspace(0.0, cum[-1], _samples(cum[-1]))
    return t, np.stack([np.interp(t, cum, points[:, k]) for k in range(3)], axis=1)


def _gaussian(points: np.ndarray, sigma_mm: float) -> np.ndarray:
    """Each coordinate smoothed by a Gaussian of sigma_mm, the ends continued straight (so the
    curve does not shrink there)."""
    pad = int(np.ceil(4 * sigma_mm / STEP_MM))
    d0 = points[0] - points[1]
    d1 = points[-1] - points[-2]
    steps = np.arange(1, pad + 1)[:, None]
    padded = np.concatenate([points[0] + steps[::-1] * d0, points, points[-1] + steps * d1])
    k = np.exp(-0.5 * (np.arange(-pad, pad + 1) * STEP_MM / sigma_mm) ** 2)
    return np.stack([np.convolve(padded[:, j], k / k.sum(), mode="valid") for j in range(3)], axis=1)


def _curvature(arc: np.ndarray, points: np.ndarray):
    tan = np.gradient(points, arc, axis=0)
    tan /= np.linalg.norm(tan, axis=1, keepdims=True)
    return tan, np.gradient(tan, arc, axis=0)


def _smooth_path(points: np.ndarray, rho_min: float):
    """(arc (M,), points (M, 3)) of a smooth curve along the polyline through `points`, sampled
    every STEP_MM, whose radius of curvature is nowhere much below rho_min.

    A guide (the polyline smoothed by a Gaussian of rho_min / 2) is followed by pure pursuit:
    stepping along its heading, which turns towards the guide point rho_min ahead by at most
    STEP_MM / rho_min per step; the path is then smoothed over 2 mm to round off the onsets of
    the turns (which lowers the curvature, never raises it by more than a little).
    """
    g_arc, guide = _resample(points)
    g_arc, guide = _resample(_gaussian(guide, 0.5 * rho_min))
    ahead = int(round(rho_min / STEP_MM))
    window = int(round(10.0 / STEP_MM))
    max_turn = STEP_MM / rho_min
    p, h = guide[0].copy(), guide[1] - guide[0]
    h /= np.linalg.norm(h)
    at, out = 0, [p.copy()]
    for _ in range(4 * len(guide)):                    # a bound; it ends at the guide's end
        if at >= len(guide) - 2:
            break
        target = guide[min(at + ahead, len(guide) - 1)]
        d = target - p
        d /= max(np.linalg.norm(d), 1e-12)
        # the angle from atan2, not arccos: arccos(h.d) near 0 turns a last-bit change of the
        # dot product into a ~1e-8 change of the angle, which 2000 steps carried to 1e-7 mm
        cross = np.linalg.norm(np.cross(h, d))
        angle = np.arctan2(cross, h @ d)
        if angle <= max_turn:                           # within reach: head straight at it
            h = d
        else:                                           # rotate h towards d in their plane
            ortho = (d - (h @ d) * h) / cross
            h = np.cos(max_turn) * h + np.sin(max_turn) * ortho
        p = p + STEP_MM * h
        out.append(p.copy())
        lo = at
        at = lo + int(np.argmin(np.linalg.norm(guide[lo:lo + window] - p, axis=1)))
    arc, path = _resample(np.array(out))
    return _resample(_gaussian(path, 2.0))


def _at(s: np.ndarray, arc: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(s, arc, values[:, k]) for k in range(values.shape[1])], axis=1)


def _centreline(cfg: ColonConfig, rng: np.random.Generator):
    """(arc (M,), points, unit tangents, curvature vectors) of one subject's centreline."""
    layout = np.asarray(cfg.layout_mm, dtype=float)
    arc, pts = _smooth_path(layout + rng.normal(0.0, cfg.jitter_mm, layout.shape), cfg.flexure_mm)
    tan, curv = _curvature(arc, pts)
    return arc, pts, tan, curv


def _radius(cfg: ColonConfig, s: np.ndarray, length: float, rng: np.random.Generator) -> np.ndarray:
    """Mean lumen radius at arc lengths s of the body: the profile, scaled per subject, with a
    gentle wave along the length, smoothed over RADIUS_SMOOTH_MM so that its knots leave no
    crease in the wall."""
    knots = np.array(cfg.radius_profile, dtype=float)
    fine = np.linspace(0.0, length, _samples(length))
    frac = fine / length
    r = np.interp(frac, knots[:, 0], knots[:, 1])
    r = r * rng.uniform(1 - cfg.radius_jitter, 1 + cfg.radius_jitter) \
        * (1 + 0.3 * cfg.radius_jitter * np.sin(2 * np.pi * frac * rng.uniform(2.0, 4.0) + rng.uniform(0, 2 * np.pi)))
    half = int(3 * RADIUS_SMOOTH_MM / STEP_MM)
    k = np.exp(-0.5 * (np.arange(-half, half + 1) * STEP_MM / RADIUS_SMOOTH_MM) ** 2)
    r = np.convolve(np.pad(r, half, mode="edge"), k / k.sum(), mode="valid")
    return np.interp(s, fine, r)


def _touches_itself(centres: np.ndarray, s: np.ndarray, reach: np.ndarray) -> bool:
    """Whether two parts of the tube that are far apart along it come within GAP_MM of each
    other: their centres closer than the sum of their largest wall radii (`reach`) + GAP_MM.
    (Near each other along the tube the wall is kept apart by clear_of_bend instead.)"""
    limit = 2 * reach.max() + GAP_MM
    pairs = cKDTree(centres).query_pairs(limit, output_type="ndarray")
    if not len(pairs):
        return False
    i, j = pairs[:, 0], pairs[:, 1]
    far = np.abs(s[i] - s[j]) > np.pi * reach.max()
    d = np.linalg.norm(centres[i] - centres[j], axis=1)
    return bool(np.any(far & (d < reach[i] + reach[j] + GAP_MM)))


def _haustra(cfg: ColonConfig, s: np.ndarray, phi: np.ndarray, radius: np.ndarray, envelope: np.ndarray,
             ring_step: float, rng: np.random.Generator) -> np.ndarray:
    """Radial displacement (rings, segments) mm of taeniae, semilunar folds and haustral bulges."""
    S = s[:, None]
    length = s[-1] - s[0]
    # taeniae: three bands 120 degrees apart, winding slowly
    theta0 = rng.uniform(0, 2 * np.pi)
    wind = 0.35 * np.sin(2 * np.pi * s / length * rng.uniform(0.5, 1.5) + rng.uniform(0, 2 * np.pi))
    rel = np.mod(phi[None, :] - theta0 - wind[:, None], 2 * np.pi)           # from taenia 0
    sector = np.minimum((rel // (2 * np.pi / 3)).astype(int), 2)
    u = rel / (2 * np.pi / 3) - sector                                        # 0..1 between two taeniae
    crescent = np.sin(np.pi * u)
    to_taenia = np.minimum(u, 1 - u) * (2 * np.pi / 3) * radius[:, None]      # mm along the wall
    taenia = cfg.taenia_depth_mm * np.exp(-0.5 * (to_taenia / cfg.taenia_width_mm) ** 2)
    # folds: each sector its own staggered sequence of crescents; a fold is never thinner than
    # the ring spacing, so a coarse mesh does not alias it into spikes
    width = max(cfg.fold_width_mm, 0.75 * ring_step)
    arched = S - cfg.fold_arch_mm * crescent                                  # crest position along s
    folds = np.zeros_like(rel)
    bulge = np.zeros_like(rel)
    for k in range(3):
        lo, hi = cfg.haustra_spacing_mm
        at = [s[0] + rng.uniform(0, hi)]
        while at[-1] < s[-1] + hi:
            at.append(at[-1] + rng.uniform(lo, hi))
        at = np.array(at)
        heights = rng.uniform(*cfg.fold_height, len(at))
        mine = sector == k
        t = arched[mine]
        j = np.clip(np.searchsorted(at, t), 1, len(at) - 1)
        prev, nxt = at[j - 1], at[j]
        ring_r = np.broadcast_to(radius[:, None], rel.shape)[mine]
        # nearest two crests give the fold; the haustrum between them bulges as a sine hump
        h_prev, h_next = heights[j - 1] * ring_r, heights[j] * ring_r
        folds[mine] = (h_prev * np.exp(-0.5 * ((t - prev) / width) ** 2)
                       + h_next * np.exp(-0.5 * ((t - nxt) / width) ** 2)) * crescent[mine] ** 0.6
        bulge[mine] = np.sin(np.pi * np.clip((t - prev) / (nxt - prev), 0, 1)) ** 2 * crescent[mine]
    return envelope[:, None] * (cfg.haustra_bulge_mm * bulge - folds - taenia)


def _undulation(cfg: ColonConfig, s: np.ndarray, phi: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A few smooth modes, periodic in phi, peak amplitude noise_mm."""
    S, P = s[:, None], phi[None, :]
    noise = np.zeros((len(s), len(phi)))
    amps = rng.uniform(0.3, 1.0, 8)
    for amp in amps:
        m = rng.integers(0, 4)
        noise += amp * np.cos(m * P + 2 * np.pi * S / rng.uniform(40.0, 200.0) + rng.uniform(0, 2 * np.pi))
    return noise * cfg.noise_mm / amps.sum()


def make_colon(cfg: ColonConfig, rng: np.random.Generator) -> Lumen:
    """Build the lumen surface of one subject; the same rng state gives the same colon."""
    n_cap, n_body = ring_counts(cfg.rings)
    radius_draw = rng.integers(0, 2**63)     # the radius profile is drawn once the length is known
    for _ in range(REDRAWS):
        arc, pts, tan, curv = _centreline(cfg, rng)
        L = arc[-1]
        s_body = np.linspace(0.0, L, n_body)
        radius_body = _radius(cfg, s_body, L, np.random.default_rng(radius_draw))
        reach = radius_body + cfg.haustra_bulge_mm + cfg.noise_mm
        if not _touches_itself(_at(s_body, arc, pts), s_body, reach):
            break
    else:
        raise EndosimError(f"anatomy.layout_mm: the colon touched itself in {REDRAWS} draws; "
                           "spread the layout points or reduce anatomy.jitter_mm or the radii")
    r0, r1 = radius_body[0], radius_body[-1]
    s, shrink = dome_rings(s_body, r0, r1, n_cap)
    inside = np.clip(s, 0.0, L)
    t_ring = _at(inside, arc, tan)
    t_ring /= np.linalg.norm(t_ring, axis=1, keepdims=True)
    centres = _at(inside, arc, pts) + (np.minimum(s, 0.0) + np.maximum(s - L, 0.0))[:, None] * t_ring
    bend = _at(inside, arc, curv) * (s == inside)[:, None]         # the domes are straight
    radius = np.interp(inside, s_body, radius_body) * shrink
    up = np.array([0.0, 0.0, 1.0]) if abs(t_ring[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    normal, binormal = rotation_minimising_frames(t_ring, up)     # anterior, unless along it

    phi = np.linspace(0.0, 2 * np.pi, cfg.segments, endpoint=False)
    a, b = cfg.haustra_span
    frac = inside / L
    envelope = smoothstep((frac - a) / 0.03) * smoothstep((b - frac) / 0.03)
    offset = _haustra(cfg, s, phi, radius, envelope, L / n_body, rng) + _undulation(cfg, s, phi, rng)
    wall = radius[:, None] + offset * shrink[:, None]
    wall = np.maximum(wall, 0.35 * radius[:, None])          # folds never close the lumen
    direction = ring_directions(phi, normal, binormal)
    wall = clear_of_bend(wall, direction, bend)
    pole0 = _at(np.array([0.0]), arc, pts)[0] - r0 * t_ring[0]
    pole1 = _at(np.array([L]), arc, pts)[0] + r1 * t_ring[-1]
    vertices, faces, uv = tube_mesh(centres, direction, wall, pole0, pole1, (s + r0) / (L + r0 + r1))
    return Lumen(vertices=vertices, faces=faces, uv=uv, arc=s + r0, centres=centres,
                 tangent=t_ring, normal=normal, binormal=binormal, wall_min=wall.min(axis=1),
                 body=(float(r0), float(r0 + L)), withdrawal=-1.0)
