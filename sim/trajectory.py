"""Endoscope path inside the lumen: (N, 4, 4) OpenCV camera-to-world poses and timestamps.

The path is drawn per sequence so that a dataset's clips move the way an endoscopist moves the
tip, not all the same way:
- Along the lumen, the tip makes strokes: it pushes (advances along +arc, towards the antrum
  in the stomach), pulls back, or pauses and only looks around, each stroke lasting
  `stroke_s` seconds. The sequence's own speed is drawn log-uniformly from `speed_mm_s` (a
  few mm/s to about 40 mm/s); each stroke moves at 0.7-1.3 times it. A stroke heads back towards where the clip
  started with probability 0.5 + 0.45 min(1, distance / HOME_MM), as when surveying one region; one that
  would leave `span` turns back or stops at its end. It starts anywhere in `span`, in
  either direction. In a lumen with a withdrawal direction (the colon, `Lumen.withdrawal`) the
  clip is a withdrawal as in colonoscopy instead: it starts anywhere in `span` moving in that
  direction, WITHDRAW of the strokes pull back and the rest re-advance half as far, to look
  again behind a fold. The planned arc length is smoothed by a Hann window sized from the speed,
  so acceleration stays below ACCEL_MM (mm per frame^2 at 30 fps) and the smoothed path, a weighted mean
  of planned positions, never leaves `span`.
- Sideways, it drifts slowly within the free part of the lumen (`offset`), shrunk wherever the
  exact distance to the mesh says it would come closer to the wall than `wall_margin_mm`. With
  fluid (sim/fluid.py) the mesh is the union of the wall, the pool's sheet and the bubbles, and
  the camera also stays `wall_margin_mm` above the pool's level and outside every bubble.
- The view direction holds for `glance_s` seconds, then turns to a new yaw / pitch (up to
  `look_deg` off the centreline direction) and roll (up to `roll_deg`) along a raised-cosine
  profile. A fraction `burst` of the turns are fast re-orientations whose peak rate is
  `burst_deg` per frame; every turn keeps its angular acceleration below ACCEL_DEG.
Each random process is drawn in time order from its own Generator (split off the given one with
a fixed number of draws), so the first k poses do not depend on how many frames are asked for.
The drawn values are returned with the poses (meta.json records them under source.motion), and
endosim.motion measures what they give.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from endosim import EndosimError
from endosim.config import SceneValueError, TrajectoryConfig
from endosim.motion import steps
from sim.lumen import Lumen

__all__ = ["smooth_signal", "WallProximity", "ACCEL_MM", "ACCEL_DEG", "Trajectory", "make_trajectory", "motion_stats"]

if TYPE_CHECKING:
    from sim.fluid import Fluid


def smooth_signal(rng: np.random.Generator, t: np.ndarray, freq_hz: tuple[float, float],
                  terms: int = 3) -> np.ndarray:
    """A smooth random signal in [-1, 1]: a few sinusoids, normalised by their amplitude sum."""
    amps = rng.uniform(0.4, 1.0, terms)
    freqs = rng.uniform(*freq_hz, terms)
    phases = rng.uniform(0.0, 2 * np.pi, terms)
    return (amps[:, None] * np.sin(2 * np.pi * freqs[:, None] * t[None] + phases[:, None])).sum(0) / amps.sum()


def _rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations by angle (N,) about unit axes (N, 3) (Rodrigues)."""
    x, y, z = axis.T
    k = np.zeros((len(angle), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 0] = -z, y, z
    k[:, 1, 2], k[:, 2, 0], k[:, 2, 1] = -x, -y, x
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def _interp_rows(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(x, xp, fp[:, k]) for k in range(fp.shape[1])], axis=1)


class WallProximity:
    """Exact point-to-surface distances, computed only where they can be below a limit.

    A k-d tree of the vertices gives the nearest-vertex distance d_v, an upper bound; every
    surface point lies within the longest edge of some vertex, so d_v - longest_edge is a lower
    bound. Only points whose lower bound is under the limit get the exact distance, from the
    triangles around their nearby vertices.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.vertices, self.faces = vertices, faces
        self.tree = cKDTree(vertices)
        tri = vertices[faces]
        self.reach = float(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max())
        # vertex -> faces adjacency in CSR form
        order = np.argsort(faces.ravel(), kind="stable")
        self._face_of = order // 3
        self._start = np.searchsorted(faces.ravel()[order], np.arange(len(vertices) + 1))

    def distance(self, points: np.ndarray, limit: float) -> np.ndarray:
        """(N,) distances; exact where below `limit`, otherwise some value >= limit."""
        d_v, _ = self.tree.query(points)
        out = d_v.copy()
        for i in np.flatnonzero(d_v - self.reach < limit):
            near = self.tree.query_ball_point(points[i], d_v[i] + self.reach)
            faces = np.unique(np.concatenate([self._face_of[self._start[v]:self._start[v + 1]] for v in near]))
            tri = self.vertices[self.faces[faces]]
            closest = _closest_point(tri, np.broadcast_to(points[i], (len(faces), 3)))
            out[i] = np.linalg.norm(closest - points[i], axis=1).min()
        return out


def _closest_point(triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    # trimesh is imported here, when a point comes near the wall: importing it costs ~0.4 s of
    # every render's start-up, and most paths never come that close
    import trimesh.triangles
    return trimesh.triangles.closest_point(triangles, points)


# Smoothness guarantees (tests pin them): translation acceleration and angular acceleration of
# each view angle, per frame^2.
ACCEL_MM = 0.12
ACCEL_DEG = 0.25
NORMAL_TURN_DEG = 1.0        # peak rate of an ordinary (non-burst) turn, degrees per frame
# The three limits above are per frame at this frame rate (108 mm/s^2, 225 deg/s^2, 30 deg/s);
# another fps scales them so that the motion is the same in seconds.
REFERENCE_FPS = 30.0
HOME_MM = 30.0               # strokes head back to the start the more surely the farther away
WITHDRAW = 0.75              # in a withdrawal, the fraction of moving strokes that pull back


class Trajectory(NamedTuple):
    timestamps: np.ndarray       # (N,) s
    poses: np.ndarray            # (N, 4, 4) camera-to-world, OpenCV axes, mm
    drawn: dict                  # the per-sequence values drawn (JSON-ready)


def _stroke_arc(cfg: TrajectoryConfig, rng: np.random.Generator, frames: int, lo: float,
                hi: float, withdrawal: float | None = None) -> tuple[np.ndarray, dict]:
    """(arc length (frames,) mm, drawn values): strokes planned frame by frame, then smoothed.
    withdrawal: None surveys around the start; +1 / -1 withdraws along that arc direction."""
    speed = float(np.exp(rng.uniform(*np.log(cfg.speed_mm_s)))) / cfg.fps      # mm per frame
    # a Hann window of 2w + 1 taps turns a velocity step dv into accelerations <= dv / (w + 1);
    # the largest step is a reversal at the fastest stroke (2 x 1.3 x speed)
    accel = ACCEL_MM * (REFERENCE_FPS / cfg.fps) ** 2                       # mm per frame^2
    w = max(int(np.ceil(2.6 * speed / accel)) - 1, round(0.25 * cfg.fps), 1)
    arc0 = float(rng.uniform(lo, hi))
    direction = 1.0 if rng.random() < 0.5 else -1.0
    if withdrawal is not None:
        direction = float(withdrawal)
    start_direction = direction
    n = frames + 2 * w                      # planned from frame -w to frame frames - 1 + w
    velocity = np.zeros(n)
    arc, k = arc0, 0
    while k < n:
        length = max(1, round(rng.uniform(*cfg.stroke_s) * cfg.fps))
        if rng.random() < cfg.pause:
            v = 0.0
        else:
            if withdrawal is not None:
                # a withdrawal: mostly pull back; now and then push in again, half as far
                back = rng.random() < WITHDRAW
                direction = float(withdrawal) if back else -float(withdrawal)
                v = speed * rng.uniform(0.7, 1.3)
                if not back:
                    length = max(1, length // 2)
            else:
                # survey around where the clip started: far from it, head back (balances
                # advancing and withdrawing, and the turn the bent lumen imposes on the view)
                home = -np.sign(arc - arc0) or direction
                toward = 0.5 + 0.45 * min(1.0, abs(arc - arc0) / HOME_MM)
                direction = home if rng.random() < toward else -home
                v = speed * rng.uniform(0.7, 1.3)
                if direction == home and arc != arc0:    # a return stroke ends about at the start
                    length = max(1, min(length, round(abs(arc - arc0) / v * rng.uniform(0.8, 1.2))))
            room = hi - arc if direction > 0 else arc - lo
            if v * length > room:           # turn back, or stop at the end of the span
                other = arc - lo if direction > 0 else hi - arc
                if other > room:
                    direction, room = -direction, other
                length = max(1, min(length, int(room / v)))
                v = min(v, room / length)
        velocity[k:k + length] = direction * v
        arc = float(np.clip(arc + direction * v * min(length, n - k), lo, hi))
        k += length
    planned = np.clip(arc0 + np.concatenate([[0.0], np.cumsum(velocity[:-1])]), lo, hi)
    taps = 1.0 + np.cos(np.pi * np.arange(-w, w + 1) / (w + 1))
    smoothed = np.convolve(planned, taps / taps.sum(), mode="valid")
    return smoothed, {"speed_mm_s": speed * cfg.fps, "start_arc_mm": arc0,
                      "start_direction": "advance" if start_direction > 0 else "withdraw",
                      "smoothing_frames": 2 * w + 1}


def _glances(rng: np.random.Generator, frames: int, amplitude_deg: float, fps: float,
             glance_s: tuple[float, float], burst: float, burst_deg: float) -> tuple[np.ndarray, int]:
    """(angle (frames,) degrees in [-amplitude, amplitude], number of bursts): holds of glance_s
    seconds joined by raised-cosine turns; a turn of A degrees over D frames peaks at
    pi A / (2 D) deg/frame and pi^2 A / (2 D^2) deg/frame^2, so D is chosen to keep both limits."""
    out = np.empty(frames)
    value = rng.uniform(-1.0, 1.0)
    k, bursts = 0, 0
    while k < frames:
        hold = max(1, round(rng.uniform(*glance_s) * fps))
        out[k:k + hold] = value
        k += hold
        fast = rng.random() < burst
        target = rng.uniform(-1.0, 1.0)
        if fast:    # a burst swings across: from one side of the range to the other
            target = -np.sign(value or 1.0) * rng.uniform(0.5, 1.0)
        a = abs(target - value) * amplitude_deg
        peak = burst_deg if fast else min(NORMAL_TURN_DEG * REFERENCE_FPS / fps, burst_deg)
        d = max(np.pi * a / (2 * peak), np.pi * np.sqrt(a / (2 * ACCEL_DEG * (REFERENCE_FPS / fps) ** 2)), 2.0)
        d = int(np.ceil(d if fast else max(d, rng.uniform(1.0, 3.0) * fps)))
        tau = np.arange(1, d + 1) / d
        turn = value + (target - value) * 0.5 * (1.0 - np.cos(np.pi * tau))
        out[k:k + d] = turn[:max(0, min(d, frames - k))]
        k += d
        bursts += fast and k - d < frames
        value = target
    return amplitude_deg * out, int(bursts)


def make_trajectory(cfg: TrajectoryConfig, lumen: Lumen, frames: int,
                    rng: np.random.Generator, fluid: "Fluid | None" = None) -> Trajectory:
    """The endoscope path of one sequence: timestamps, camera-to-world poses, drawn values.
    ``fluid``: the pool and bubbles the camera keeps wall_margin_mm from too (the draws are
    the same with or without it; only where the drift is shrunk can differ)."""
    if frames < 1:
        raise EndosimError(f"a trajectory needs at least 1 frame, got {frames}")
    # one Generator per process, split off with a fixed number of draws: prefix-stable paths
    seeds = rng.integers(0, 2**63, size=6)
    r_arc, r_drift, r_yaw, r_pitch, r_roll, r_wobble = (np.random.default_rng(int(s)) for s in seeds)
    t = np.arange(frames) / cfg.fps
    lo, hi = lumen.body
    a_lo, a_hi = lo + cfg.span[0] * (hi - lo), lo + cfg.span[1] * (hi - lo)
    arc, drawn = _stroke_arc(cfg, r_arc, frames, a_lo, a_hi, lumen.withdrawal)

    centre = _interp_rows(arc, lumen.arc, lumen.centres)
    tangent = _interp_rows(arc, lumen.arc, lumen.tangent)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = _interp_rows(arc, lumen.arc, lumen.normal)
    normal -= (normal * tangent).sum(1, keepdims=True) * tangent
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    binormal = np.cross(tangent, normal)

    # Lateral drift inside the disc the margin leaves free, shrunk where the mesh says so.
    free = np.interp(arc, lumen.arc, lumen.wall_min) - cfg.wall_margin_mm
    if np.any(free <= 0):
        i = int(np.argmax(free <= 0))
        raise SceneValueError(f"the lumen at arc {arc[i]:.0f} mm is narrower than trajectory.wall_margin_mm "
                           f"= {cfg.wall_margin_mm} mm: reduce the margin or trajectory.span")
    if fluid is not None and fluid.level_mm > 0:
        flooded = centre @ fluid.up - fluid.height < cfg.wall_margin_mm
        if flooded.any():
            i = int(np.argmax(flooded))
            raise SceneValueError(f"the fluid pool (fluid.level_mm = {fluid.level_mm} mm) comes within "
                                  f"trajectory.wall_margin_mm = {cfg.wall_margin_mm} mm of the centreline at arc "
                                  f"{arc[i]:.0f} mm: give a shallower pool, a smaller margin or another "
                                  "trajectory.span")
    u, v = smooth_signal(r_drift, t, (0.04, 0.15)), smooth_signal(r_drift, t, (0.04, 0.15))
    drift = cfg.offset * free[:, None] * (u[:, None] * normal + v[:, None] * binormal) / np.sqrt(2)
    position = centre + drift
    from sim.fluid import union  # the wall alone without fluid
    mesh = union(lumen, fluid)
    wall = WallProximity(mesh.vertices, mesh.faces)
    for _ in range(20):
        too_close = wall.distance(position, cfg.wall_margin_mm) < cfg.wall_margin_mm
        if fluid is not None:
            too_close |= fluid.too_close(position, cfg.wall_margin_mm)
        if not too_close.any():
            break
        drift[too_close] *= 0.7
        position = centre + drift
    else:
        what = "wall" if fluid is None else "wall, the fluid and the bubbles"
        raise SceneValueError(f"could not keep the camera trajectory.wall_margin_mm from the {what}: "
                              "reduce the margin, trajectory.offset or trajectory.span")

    # Orientation: start from the centreline frame (optical axis along the tangent, image x to
    # the lumen's normal: the stomach's greater curvature), then yaw, pitch and roll away from
    # it. 10 % of each view angle is a slow wobble, so the view is never exactly still.
    def angle(r, amplitude, burst):
        glance, bursts = _glances(r, frames, 0.9 * amplitude, cfg.fps, cfg.glance_s, burst, cfg.burst_deg)
        return np.radians(glance + 0.1 * amplitude * smooth_signal(r_wobble, t, (0.05, 0.25))), bursts
    yaw, n_yaw = angle(r_yaw, cfg.look_deg, cfg.burst)
    pitch, n_pitch = angle(r_pitch, cfg.look_deg, cfg.burst)
    roll, n_roll = angle(r_roll, cfg.roll_deg, cfg.burst / 2)    # twisting the scope is slower
    base = np.stack([normal, np.cross(tangent, normal), tangent], axis=2)   # columns x, y, z
    R = base @ _rotation(np.tile([0.0, 1.0, 0.0], (frames, 1)), yaw) \
        @ _rotation(np.tile([1.0, 0.0, 0.0], (frames, 1)), pitch) \
        @ _rotation(np.tile([0.0, 0.0, 1.0], (frames, 1)), roll)
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, :3, :3] = R
    poses[:, :3, 3] = position
    drawn["bursts"] = n_yaw + n_pitch + n_roll
    return Trajectory(t, poses, drawn)


def motion_stats(poses: np.ndarray) -> dict:
    """Per-frame translation (mm) and rotation (deg) between consecutive poses: min/mean/max
    (meta.json's summary; endosim.motion.motion_statistics has the full picture)."""
    trans, rot = steps(poses)
    if len(trans) == 0:
        return {}
    trans, rot = np.linalg.norm(trans, axis=1), np.linalg.norm(rot, axis=1)
    return {"translation_mm": [float(trans.min()), float(trans.mean()), float(trans.max())],
            "rotation_deg": [float(rot.min()), float(rot.mean()), float(rot.max())]}
