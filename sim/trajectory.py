"""Endoscope path inside the lumen: (N, 4, 4) OpenCV camera-to-world poses and timestamps.

The tip advances from the upper body towards the antrum and withdraws again (one cycle every
`cycle_s` seconds at the mean rate, the rate itself drifting), drifts sideways within the free
part of the lumen, and looks around (yaw, pitch, roll) while staying roughly aimed down the
centreline, the way an endoscopist surveys the stomach. All motion is a sum of a few smooth
sinusoids drawn from the seed, so position and orientation are smooth in time.

With the default scene at 30 fps the per-frame motion is 0-1 mm of translation (mean about
0.33 mm, i.e. 10 mm/s; peaks of 0.55-0.75 mm) and 0-2 degrees of rotation (mean about 0.75);
`motion_stats` measures it, meta.json records it, and a test pins the ranges. The camera centre
never comes closer to the wall than `wall_margin_mm`: the lateral drift is shrunk wherever the
distance to the mesh says it would.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from endosim import EndosimError
from endosim.config import TrajectoryConfig
from sim.anatomy import Stomach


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
            closest = trimesh.triangles.closest_point(tri, np.broadcast_to(points[i], (len(faces), 3)))
            out[i] = np.linalg.norm(closest - points[i], axis=1).min()
        return out


def make_trajectory(cfg: TrajectoryConfig, stomach: Stomach, frames: int,
                    rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(timestamps (N,) s, poses (N, 4, 4) camera-to-world, OpenCV axes, mm)."""
    if frames < 1:
        raise EndosimError(f"a trajectory needs at least 1 frame, got {frames}")
    t = np.arange(frames) / cfg.fps
    lo, hi = stomach.body
    a_lo, a_hi = lo + cfg.span[0] * (hi - lo), lo + cfg.span[1] * (hi - lo)

    # Advance / withdraw: a cosine cycle in arc length driven by a drifting, always positive rate.
    rate = (1.0 + cfg.rate_jitter * smooth_signal(rng, t, (0.03, 0.15))) / cfg.cycle_s
    phase = rng.uniform(0.0, 0.1) + np.concatenate([[0.0], np.cumsum(rate[1:] + rate[:-1]) / (2 * cfg.fps)])
    arc = a_lo + (a_hi - a_lo) * 0.5 * (1.0 - np.cos(2 * np.pi * phase))

    centre = _interp_rows(arc, stomach.arc, stomach.centres)
    tangent = _interp_rows(arc, stomach.arc, stomach.tangent)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = _interp_rows(arc, stomach.arc, stomach.normal)
    normal -= (normal * tangent).sum(1, keepdims=True) * tangent
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    binormal = np.cross(tangent, normal)

    # Lateral drift inside the disc the margin leaves free, shrunk where the mesh says so.
    free = np.interp(arc, stomach.arc, stomach.wall_min) - cfg.wall_margin_mm
    if np.any(free <= 0):
        i = int(np.argmax(free <= 0))
        raise EndosimError(f"the lumen at arc {arc[i]:.0f} mm is narrower than trajectory.wall_margin_mm "
                           f"= {cfg.wall_margin_mm} mm: reduce the margin or trajectory.span")
    u, v = smooth_signal(rng, t, (0.05, 0.3)), smooth_signal(rng, t, (0.05, 0.3))
    drift = cfg.offset * free[:, None] * (u[:, None] * normal + v[:, None] * binormal) / np.sqrt(2)
    position = centre + drift
    wall = WallProximity(stomach.vertices, stomach.faces)
    for _ in range(20):
        too_close = wall.distance(position, cfg.wall_margin_mm) < cfg.wall_margin_mm
        if not too_close.any():
            break
        drift[too_close] *= 0.7
        position = centre + drift
    else:
        raise EndosimError("could not keep the camera trajectory.wall_margin_mm from the wall: "
                           "reduce the margin, trajectory.offset or trajectory.span")

    # Orientation: start from the centreline frame (optical axis along the tangent, image x to
    # the greater curvature), then yaw, pitch and roll away from it.
    yaw = np.radians(cfg.look_deg) * smooth_signal(rng, t, (0.05, 0.25))
    pitch = np.radians(cfg.look_deg) * smooth_signal(rng, t, (0.05, 0.25))
    roll = np.radians(cfg.roll_deg) * smooth_signal(rng, t, (0.03, 0.15))
    base = np.stack([normal, np.cross(tangent, normal), tangent], axis=2)   # columns x, y, z
    R = base @ _rotation(np.tile([0.0, 1.0, 0.0], (frames, 1)), yaw) \
        @ _rotation(np.tile([1.0, 0.0, 0.0], (frames, 1)), pitch) \
        @ _rotation(np.tile([0.0, 0.0, 1.0], (frames, 1)), roll)
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, :3, :3] = R
    poses[:, :3, 3] = position
    return t, poses


def motion_stats(poses: np.ndarray) -> dict:
    """Per-frame translation (mm) and rotation (deg) between consecutive poses: min/mean/max."""
    if len(poses) < 2:
        return {}
    T = np.linalg.inv(poses[:-1]) @ poses[1:]
    trans = np.linalg.norm(T[:, :3, 3], axis=1)
    rot = np.degrees(np.arccos(np.clip((np.trace(T[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1)))
    return {"translation_mm": [float(trans.min()), float(trans.mean()), float(trans.max())],
            "rotation_deg": [float(rot.min()), float(rot.mean()), float(rot.max())]}
