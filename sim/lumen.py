"""The lumen every anatomy kind builds and the trajectory and renderer consume: a closed tube
around a centreline, seen from inside (triangles face the lumen), in millimetres.

The tube helpers shared by the generators (sim/anatomy.py, sim/colon.py) live here too: ring
arc lengths with a dome at each end, rotation-minimising frames, the bend clearance that keeps
neighbouring rings from crossing, and the triangulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from endosim.anatomy_kinds import KINDS

__all__ = [
    "Lumen", "make_lumen", "smoothstep", "ring_counts", "dome_rings", "rotation_minimising_frames", "clear_of_bend",
    "ring_directions", "tube_mesh", "tube_faces",
]


@dataclass(frozen=True)
class Lumen:
    """The lumen surface and the centreline frames a trajectory is planned in.

    vertices (V, 3) float64 mm, faces (F, 3) int64 (counter-clockwise seen from inside),
    uv (V, 2) in [0, 1] (u along the centreline, v around it). The ring column at angle 2*pi
    duplicates the one at 0 (same positions, v = 1) so the texture has a seam, not a jump.

    arc (R,) arc length of each ring's centre along the centreline, from the first pole;
    centres (R, 3), tangent/normal/binormal (R, 3) rotation-minimising frames, wall_min (R,)
    the smallest wall radius of each ring. body: the arc interval between the two end domes,
    where a trajectory may travel. withdrawal: None for an organ that is surveyed back and forth
    (the stomach), else the sign (+1 / -1) of the arc direction the endoscope is withdrawn in
    (the colon: towards the anus), which the trajectory then follows; the camera always looks
    along +tangent.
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
    body: tuple[float, float]
    withdrawal: float | None = None


def make_lumen(anatomy, rng: np.random.Generator) -> Lumen:
    """The lumen of the scene's anatomy kind (endosim.anatomy_kinds.KINDS), drawn from rng."""
    return KINDS[anatomy.kind].load_generator()(anatomy, rng)


def smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def ring_counts(rings: int) -> tuple[int, int]:
    """(rings of each end dome, rings of the body) for `rings` rings in all; the body's two end
    rings are where the domes start, so they are replaced by dome rings (dome_rings)."""
    n_cap = max(8, rings // 12)
    return n_cap, rings - 2 * n_cap + 2


def dome_rings(s_body: np.ndarray, r0: float, r1: float, n_cap: int):
    """Arc lengths s of the rings of a tube body (uniform rings s_body from 0 to L) closed by a
    dome at each end, and each ring's radius factor (1 on the body). A dome's rings fall as a
    quarter circle of its end radius (r0, r1), sampled in angle so that the pole is fine."""
    length = s_body[-1]
    ang = np.linspace(0.0, 0.5 * np.pi, n_cap + 1)[1:]        # excludes the pole itself
    s = np.concatenate([-r0 * np.cos(ang), s_body[1:-1], length + r1 * np.cos(ang[::-1])])
    shrink = np.ones_like(s)
    shrink[:n_cap] = np.sin(ang)
    shrink[-n_cap:] = np.sin(ang[::-1])
    return s, shrink


def rotation_minimising_frames(tangent: np.ndarray, first_normal: np.ndarray):
    """Normals and binormals transported along the tangents without twisting (double reflection
    would be more exact; projection is enough for a curve sampled this finely)."""
    n = np.empty_like(tangent)
    n[0] = first_normal - first_normal @ tangent[0] * tangent[0]
    n[0] /= np.linalg.norm(n[0])
    for i in range(1, len(tangent)):
        v = n[i - 1] - n[i - 1] @ tangent[i] * tangent[i]
        n[i] = v / np.linalg.norm(v)
    return n, np.cross(tangent, n)


def clear_of_bend(wall: np.ndarray, direction: np.ndarray, bend: np.ndarray) -> np.ndarray:
    """Pull the inner side of the bend in so that neighbouring rings never cross.

    Ring planes at a bend of radius rho meet on a line rho from the centreline, on the side the
    curve turns to; wall beyond it would fold over itself (inside-out faces). The component of
    the wall towards the centre of curvature is squashed smoothly below 0.85 rho (a * tanh(x/a)),
    which leaves the inner side of a bend with a notch (the stomach's angular incisure).
    """
    kappa = np.linalg.norm(bend, axis=1)
    towards = np.einsum("rsk,rk->rs", direction, bend / np.maximum(kappa, 1e-12)[:, None])
    inner = np.maximum(wall * towards, 0.0)                      # distance towards the centre
    limit = 0.85 / np.maximum(kappa, 1e-9)[:, None]
    squashed = limit * np.tanh(inner / limit)
    safe = np.maximum(inner, 1e-6)
    scale = np.where(inner > 1e-6, squashed / safe, 1.0)
    return wall * scale


def ring_directions(phi: np.ndarray, normal: np.ndarray, binormal: np.ndarray) -> np.ndarray:
    """(R, S, 3) unit vectors from each ring's centre at the angles phi (from the normal)."""
    return (np.cos(phi)[None, :, None] * normal[:, None, :]
            + np.sin(phi)[None, :, None] * binormal[:, None, :])


def tube_mesh(centres: np.ndarray, direction: np.ndarray, wall: np.ndarray, pole0: np.ndarray,
              pole1: np.ndarray, u_ring: np.ndarray):
    """(vertices, faces, uv) of the rings centres + wall * direction, a seam column, and a
    pole at each end; u_ring (R,) the texture u of each ring."""
    n_seg = wall.shape[1]
    ring_pts = centres[:, None, :] + wall[..., None] * direction           # (R, S, 3)
    ring_pts = np.concatenate([ring_pts, ring_pts[:, :1]], axis=1)         # seam column
    n_rings, n_col = ring_pts.shape[:2]
    vertices = np.concatenate([ring_pts.reshape(-1, 3), pole0[None], pole1[None]])
    uv = np.concatenate([
        np.stack(np.broadcast_arrays(u_ring[:, None], np.arange(n_col)[None, :] / n_seg), -1).reshape(-1, 2),
        [[0.0, 0.5], [1.0, 0.5]]])
    faces = tube_faces(n_rings, n_col, len(vertices) - 2, len(vertices) - 1)
    return vertices, faces, uv


def tube_faces(n_rings: int, n_col: int, pole0: int, pole1: int) -> np.ndarray:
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
