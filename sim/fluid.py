"""Optional fluid pool and bubbles ([fluid], docs/scenes.md "Fluid and bubbles"): extra triangle
meshes inside a lumen, rendered and ray-cast with the wall, so depth sees them.

- The pool: the plane perpendicular to ``gravity`` at ``level_mm`` above the lumen's lowest
  point (along gravity), where it lies inside the lumen. Its outline is where the plane cuts
  the wall mesh; inside it is the one sheet over the lowest point (other hollows below the
  level stay dry). It is triangulated on a square grid of CELL_MM that runs OVERSHOOT_CELLS
  past the wall: the lumen is a closed surface seen from inside, so plane beyond the wall is
  hidden behind it, and the waterline, where the ray caster meets the plane or the wall, is
  exact and without gaps at any image size.
- Bubbles: spheres on the wall (above the pool), their centres EMBED x radius inside the lumen
  from a wall vertex, so a cap of 1 + EMBED radii shows and the rest hides behind the wall.

Whatever is random (where the bubbles sit, their radii) comes from the Generator the caller
passes, which sim/generate.py seeds from its own stream (FLUID_STREAM), so the lumen, texture
and path draws are the same with fluid on or off.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from endosim.config import FluidConfig, SceneValueError
from sim.lumen import Lumen

__all__ = [
    "CELL_MM", "OVERSHOOT_CELLS", "SPHERE_SUBDIVISIONS", "FLUID_ROUGHNESS", "FLUID_SPECULAR", "BUBBLE_ROUGHNESS",
    "BUBBLE_SPECULAR", "WATER_IOR", "Fluid", "Surfaces", "union", "make_fluid", "plane_basis", "plane_section",
    "inside_plane", "pool_sheet",
]

CELL_MM = 1.0             # grid step of the pool's triangulation (flat: only its edge depends on it)
OVERSHOOT_CELLS = 3       # the sheet runs this many cells (>= 1) past the wall, hidden behind it
EMBED = 0.3               # a bubble's centre sits this x its radius off the wall, inside the lumen
SPHERE_SUBDIVISIONS = 3   # icosphere of 1280 faces: its faces within 0.5 % of the radius of the sphere
# How they look (sim/render.py Part): the pool a glossy bile-tinted water film (water's index
# 1.33, F0 ~ 0.02), a bubble a clear film over the mucosa it sits on, sharper still.
FLUID_SPECULAR, FLUID_ROUGHNESS = 1.0, 0.03
BUBBLE_SPECULAR, BUBBLE_ROUGHNESS, BUBBLE_CLEAR = 1.0, 0.02, 0.7   # clear: mucosa's share of the colour
WATER_IOR = 1.33


@dataclass(frozen=True)
class Fluid:
    """The pool and bubbles of one subject, world mm.

    up: unit vector against gravity; height: the pool surface's height along up (points x on it
    have x . up == height); level_mm: the pool's depth at the lumen's lowest point (0: no pool).
    surface_vertices/faces: the pool's sheet, wound to face up (empty without a pool; its
    overshoot past the wall lies outside the lumen, hidden).
    centres (B, 3), radii (B,): the bubbles' spheres; bubble_vertices/faces: their meshes
    (facing out, all bubbles in one mesh)."""
    up: np.ndarray
    height: float
    level_mm: float
    surface_vertices: np.ndarray
    surface_faces: np.ndarray
    centres: np.ndarray
    radii: np.ndarray
    bubble_vertices: np.ndarray
    bubble_faces: np.ndarray
    rgb: tuple[float, float, float]           # the pool's colour ([fluid] rgb)
    bubble_rgb: tuple[float, float, float]    # the bubbles': the mucosa's, lightened (BUBBLE_CLEAR)

    def parts(self) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """(name, vertices, faces) of the non-empty components, in mesh.ply's order."""
        out = []
        if len(self.surface_faces):
            out.append(("fluid", self.surface_vertices, self.surface_faces))
        if len(self.bubble_faces):
            out.append(("bubbles", self.bubble_vertices, self.bubble_faces))
        return out

    def too_close(self, points: np.ndarray, margin: float) -> np.ndarray:
        """(N,) bool: the point is below the pool's surface or within ``margin`` above it, or
        within ``margin`` of a bubble's sphere (inside one included). The plane is taken whole
        (not only the pool's sheet), so a camera never dips under the level anywhere."""
        close = np.zeros(len(points), bool)
        if self.level_mm > 0:
            close |= points @ self.up - self.height < margin
        if len(self.radii):
            d = np.linalg.norm(points[:, None, :] - self.centres[None], axis=2) - self.radii[None]
            close |= (d < margin).any(axis=1)
        return close


@dataclass(frozen=True)
class Surfaces:
    """The union mesh that is rendered, ray-cast and written to mesh.ply: the wall first, then
    each component; ranges: name -> [first face, end face) in ``faces``; uv: the wall's, 0 for
    the others (they are not textured)."""
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    ranges: dict = field(default_factory=dict)


def union(lumen: Lumen, fluid: Fluid | None) -> Surfaces:
    """The lumen's mesh with the fluid's components appended (the lumen's own arrays without)."""
    if fluid is None:
        return Surfaces(lumen.vertices, lumen.faces, lumen.uv, {"wall": [0, len(lumen.faces)]})
    vertices, faces, uv = [lumen.vertices], [lumen.faces], [lumen.uv]
    ranges, n_v, n_f = {"wall": [0, len(lumen.faces)]}, len(lumen.vertices), len(lumen.faces)
    for name, v, f in fluid.parts():
        vertices.append(v)
        faces.append(f + n_v)
        uv.append(np.zeros((len(v), 2)))
        ranges[name] = [n_f, n_f + len(f)]
        n_v, n_f = n_v + len(v), n_f + len(f)
    return Surfaces(np.concatenate(vertices), np.concatenate(faces).astype(np.int64), np.concatenate(uv), ranges)


def make_fluid(cfg: FluidConfig, lumen: Lumen, rng: np.random.Generator,
               mucosa_rgb: tuple[float, float, float] = (0.78, 0.36, 0.30)) -> Fluid | None:
    """The pool and bubbles of ``cfg`` in ``lumen`` (None when [fluid] has neither); a pool as
    deep as the lumen is a SceneValueError."""
    if not cfg.enabled:
        return None
    up = -np.asarray(cfg.gravity, float)
    up /= np.linalg.norm(up)
    h = lumen.vertices @ up
    lowest, span = float(h.min()), float(h.max() - h.min())
    if cfg.level_mm >= span:
        raise SceneValueError(f"fluid.level_mm = {cfg.level_mm} mm fills the whole lumen, which spans "
                              f"{span:.1f} mm along fluid.gravity: give a shallower pool")
    height = lowest + cfg.level_mm
    if cfg.level_mm > 0:
        surface_v, surface_f = pool_sheet(lumen, up, height, lumen.vertices[int(np.argmin(h))])
    else:
        surface_v, surface_f = np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    centres, radii = _place_bubbles(cfg, lumen, up, height if cfg.level_mm > 0 else -np.inf, rng)
    bubble_v, bubble_f = _spheres(centres, radii)
    bubble_rgb = tuple(float(BUBBLE_CLEAR * c + (1 - BUBBLE_CLEAR)) for c in mucosa_rgb)
    return Fluid(up, float(height), float(cfg.level_mm), surface_v, surface_f, centres, radii,
                 bubble_v, bubble_f, tuple(float(c) for c in cfg.rgb), bubble_rgb)


def plane_basis(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit e1, e2 spanning the plane perpendicular to ``up``, with e1 x e2 = up."""
    helper = np.eye(3)[int(np.argmin(np.abs(up)))]
    e1 = np.cross(helper, up)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(up, e1)


def plane_section(vertices: np.ndarray, faces: np.ndarray, up: np.ndarray, height: float) -> np.ndarray:
    """(M, 2, 3) the segments where the plane x . up = height cuts the triangles: each triangle
    whose corners lie on both sides (above: > height) gives one. On a closed mesh they form
    closed loops, so a point of the plane is inside the mesh when a ray from it crosses an odd
    number of them (the even-odd rule)."""
    d = vertices[faces] @ up - height                                  # (F, 3)
    above = d > 0
    cut = above.any(axis=1) & ~above.all(axis=1)
    tri, dd, ab = vertices[faces[cut]], d[cut], above[cut]
    points = []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        crosses = ab[:, a] != ab[:, b]
        s = dd[:, a] / np.where(crosses, dd[:, a] - dd[:, b], 1.0)
        points.append((crosses, tri[:, a] + s[:, None] * (tri[:, b] - tri[:, a])))
    # each cut triangle has exactly two crossing edges: take them in edge order
    mask = np.stack([m for m, _ in points], axis=1)                    # (M, 3)
    pts = np.stack([p for _, p in points], axis=1)                     # (M, 3, 3)
    order = np.argsort(~mask, axis=1, kind="stable")[:, :2]
    return np.take_along_axis(pts, order[:, :, None], axis=1)


def inside_plane(segments_2d: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(len(v), len(u)) bool: grid point (u[i], v[j]) is inside the loops ``segments_2d``
    (M, 2, 2), by the even-odd rule along +u, one grid row at a time."""
    a, b = segments_2d[:, 0], segments_2d[:, 1]
    out = np.zeros((len(v), len(u)), bool)
    for j, vj in enumerate(v):
        hit = (a[:, 1] > vj) != (b[:, 1] > vj)
        t = (vj - a[hit, 1]) / (b[hit, 1] - a[hit, 1])
        crossing = np.sort(a[hit, 0] + t * (b[hit, 0] - a[hit, 0]))
        right = len(crossing) - np.searchsorted(crossing, u, side="right")
        out[j] = right % 2 == 1
    return out


def pool_sheet(lumen: Lumen, up: np.ndarray, height: float, lowest: np.ndarray):
    """(vertices, faces) of the pool's sheet at ``height``: the grid cells inside the lumen that
    connect to the one over the lowest wall point ``lowest``, plus OVERSHOOT_CELLS of cells past
    the wall (not into another dry hollow), two triangles a cell, facing up."""
    e1, e2 = plane_basis(up)
    seg = plane_section(lumen.vertices, lumen.faces, up, height)
    seg2 = np.stack([seg @ e1, seg @ e2], axis=-1)                     # (M, 2, 2)
    pad = (OVERSHOOT_CELLS + 1) * CELL_MM
    lo, hi = seg2.reshape(-1, 2).min(axis=0) - pad, seg2.reshape(-1, 2).max(axis=0) + pad
    nu, nv = (np.ceil((hi - lo) / CELL_MM)).astype(int)
    u = lo[0] + (np.arange(nu) + 0.5) * CELL_MM                        # cell centres
    v = lo[1] + (np.arange(nv) + 0.5) * CELL_MM
    inside = inside_plane(seg2, u, v)
    from scipy import ndimage  # here: importing it costs ~0.3 s of every render's start-up
    labels, _ = ndimage.label(inside)
    # the sheet over the lowest point: the inside cell nearest to it, seen along gravity (a pool
    # narrower than a cell has none: its cell, the overshoot covers the rest)
    target = np.array([lowest @ e1, lowest @ e2])
    jj, ii = np.nonzero(inside) if inside.any() else np.nonzero(np.ones_like(inside))
    k = int(np.argmin((u[ii] - target[0]) ** 2 + (v[jj] - target[1]) ** 2))
    if inside.any():
        pool = labels == labels[jj[k], ii[k]]
    else:
        pool = np.zeros_like(inside)
        pool[jj[k], ii[k]] = True
    dry = ndimage.binary_dilation(inside & ~pool, iterations=1)
    cells = pool | (ndimage.binary_dilation(pool, iterations=OVERSHOOT_CELLS) & ~inside & ~dry)
    # corners of the kept cells; corner (i, j) at lo + (i, j) * CELL_MM
    jc, ic = np.nonzero(cells)
    corner = np.full((nv + 1, nu + 1), -1, np.int64)
    used = np.zeros_like(corner, bool)
    for dj in (0, 1):
        for di in (0, 1):
            used[jc + dj, ic + di] = True
    corner[used] = np.arange(int(used.sum()))
    cj, ci = np.nonzero(used)
    origin = height * up
    vertices = origin + (lo[0] + ci * CELL_MM)[:, None] * e1 + (lo[1] + cj * CELL_MM)[:, None] * e2
    a, b = corner[jc, ic], corner[jc, ic + 1]            # (u, v), (u + 1, v)
    c, d = corner[jc + 1, ic], corner[jc + 1, ic + 1]    # (u, v + 1), (u + 1, v + 1)
    # counter-clockwise in (e1, e2), so the normal is e1 x e2 = up
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int64)
    return vertices, faces


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals (facing the lumen, as the faces do)."""
    fn = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    n = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)


def _place_bubbles(cfg: FluidConfig, lumen: Lumen, up: np.ndarray, surface: float,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(centres (B, 3), radii (B,)): radii uniform in bubble_radius_mm, each on a wall vertex
    drawn uniformly among those of the body (between the domes) that stand above the pool by
    more than the largest radius. Draws: all radii, then all vertices."""
    if cfg.bubbles == 0:
        return np.zeros((0, 3)), np.zeros(0)
    radii = rng.uniform(*cfg.bubble_radius_mm, cfg.bubbles)
    _, ring = cKDTree(lumen.centres).query(lumen.vertices)
    arc = lumen.arc[ring]
    ok = (arc > lumen.body[0]) & (arc < lumen.body[1]) \
        & (lumen.vertices @ up > surface + 2 * cfg.bubble_radius_mm[1])
    candidates = np.flatnonzero(ok)
    if not len(candidates):
        raise SceneValueError("fluid.bubbles: no wall above the pool to put them on: lower fluid.level_mm")
    picks = candidates[rng.integers(0, len(candidates), cfg.bubbles)]
    normals = _vertex_normals(lumen.vertices, lumen.faces)[picks]
    return lumen.vertices[picks] + EMBED * radii[:, None] * normals, radii


def _spheres(centres: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One mesh of an icosphere per (centre, radius), faces wound outwards."""
    if not len(radii):
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    import trimesh.creation  # only with bubbles: ~0.4 s to import
    unit = trimesh.creation.icosphere(subdivisions=SPHERE_SUBDIVISIONS)
    v, f = np.asarray(unit.vertices), np.asarray(unit.faces, np.int64)
    vertices = (centres[:, None, :] + radii[:, None, None] * v[None]).reshape(-1, 3)
    faces = (f[None] + len(v) * np.arange(len(radii))[:, None, None]).reshape(-1, 3)
    return vertices, faces
