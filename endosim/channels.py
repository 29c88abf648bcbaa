"""Forward optical flow and its occlusion codes, from exact depth and poses (a rigid scene).

The maths of the optional ``flow`` and ``occlusion`` channels (docs/channels.md; the files are
endosim.format's). Normals are not made here: they come from the mesh, in the renderer's own
depth cast (sim/render.py), not from differences of depth.

For pixel p = (u, v) of frame i and the next frame j = i + 1 (conventions of docs/design.md):

- ``X_i``: p back-projected at its depth, along the camera model's unit ray ``r(p)``
  (``endosim.lens.unproject_pixels``; the pinhole of K when meta.json has no ``camera``):
  ``X_i = depth * r / r_z`` for z-depth, ``X_i = depth * r`` for range;
- ``X_j = T_j_i X_i`` with ``T_j_i = inv(P_j) @ P_i`` (poses camera-to-world);
- ``flow = project(X_j) - p`` (``endosim.lens.project_rays``), u then v, in pixels.

Codes (``endosim.format.OCC_*``), first match wins:

1. ``OCC_NO_SURFACE``: depth 0 at p (flow 0);
2. ``OCC_OUT_OF_VIEW``: ``X_j`` has no pixel (behind a pinhole, beyond a lens's fold: flow 0), or
   lands outside the image (-0.5 <= u < W - 0.5, -0.5 <= v < H - 0.5; its flow is kept), or lands
   where frame j shows no surface (one of the four pixels around it has depth 0);
3. ``OCC_OCCLUDED``: frame j's depth there, bilinear between the four pixel centres around the
   landing point (clamped at the image border), disagrees with X_j's own depth (z, or range)
   by more than ``OCCLUSION_TOL`` times X_j's depth: another surface is seen there;
4. ``OCC_VALID``: the flow is a correspondence.

Why ``OCCLUSION_TOL`` = 2 %. For a visible point the two depths differ only by the error of
interpolating depth between pixel centres (float32 storage, ~1e-7, and the renderer's 1e-3 px
nudges are far below). Seen through a pinhole of focal length f px, a plane inclined at angle a
to the ray has depth z(u) with z'' = 2 z tan(a)^2 / f^2, so bilinear interpolation over one pixel
errs by at most z'' / 8 = z tan(a)^2 / (4 f^2): 2 % of z is reached only when tan(a) > 0.28 f,
i.e. beyond 88.3 degrees at the 48 px-wide test camera (f = 20 px), beyond 89.5 at the default
camera (f = 121 px), beyond 86 for the 160-degree test fisheye (51 px per radian). A nearer
surface in front of the point is caught once its depth gap exceeds 2 % (0.6 mm at 30 mm). Where
the four pixels straddle a depth edge the interpolated depth mixes both surfaces and the pixel
is marked occluded: conservative, a valid code is never a wrong correspondence. The same 2 %
is what tests/warp_numpy.py uses for its own occlusion check.

numpy only (plus endosim.lens): readers can recompute every flow file from the depth and pose
files of a sequence, and get the same values.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from endosim import format as fmt, lens as lenses
from endosim.rotations import relative_pose

__all__ = [
    "OCCLUSION_TOL", "pixel_rays", "Camera", "back_project", "point_depth", "bilinear", "forward_flow",
    "write_motion_channels",
]

OCCLUSION_TOL = 0.02     # relative depth disagreement that makes a point occluded (docstring)


# (H, W, 3) unit camera-frame rays through the pixel centres of a (W, H) image, NaN where the lens
# has none: endosim.lens's grid, named here too because the formulas above start from it.
pixel_rays = lenses.pixel_ray_grid


@dataclass(frozen=True, eq=False)
class Camera:
    """A camera as the geometry of a sequence reads it: K (OpenCV pixels, meta.json's), the lens
    model (meta.json "camera"; the pinhole of K without one) and what its depth maps store
    (meta.json "depth_kind": z-depth, or range along each pixel's ray). One type for the checks
    (endosim.check, endosim.consistency) and fusion (train.fuse); ``dataclasses.replace`` gives a
    misreading of it (another K, the other depth kind)."""
    K: np.ndarray
    lens: lenses.Lens = lenses.Lens()
    depth_kind: str = fmt.DEPTH_KIND_Z

    @classmethod
    def of(cls, seq) -> "Camera":
        """The camera of an endosim.format.Sequence."""
        return cls(np.asarray(seq.K, dtype=np.float64), seq.lens, seq.depth_kind)

    def rays(self, size: tuple[int, int]) -> np.ndarray:
        """:func:`pixel_rays`, read-only and kept for the last few cameras: the checks ask for the
        same camera's rays once per frame pair and reading (a third of their time at 640 x 512)."""
        return _cached_rays(tuple(np.asarray(self.K, dtype=np.float64).ravel()), self.lens, tuple(size))

    def points(self, depth: np.ndarray) -> np.ndarray:
        """(H, W, 3) camera-frame points of a depth map (:func:`back_project` along :meth:`rays`)."""
        h, w = depth.shape
        return back_project(depth, self.rays((w, h)), self.depth_kind)

    def depth_of(self, X: np.ndarray) -> np.ndarray:
        """What this camera's depth maps store for camera-frame points X (..., 3) (:func:`point_depth`)."""
        return point_depth(X, self.depth_kind)

    def project(self, X: np.ndarray) -> np.ndarray:
        """(..., 2) pixel positions of camera-frame points; NaN where the camera has no pixel for them."""
        return lenses.project_rays(X, self.K, self.lens)


@functools.lru_cache(maxsize=4)      # a few grids: 35 MB each at C3VD's 1350 x 1080
def _cached_rays(K: tuple, lens: lenses.Lens, size: tuple[int, int]) -> np.ndarray:
    rays = pixel_rays(np.array(K).reshape(3, 3), lens, size)
    rays.setflags(write=False)
    return rays


def back_project(depth: np.ndarray, rays: np.ndarray, depth_kind: str) -> np.ndarray:
    """(H, W, 3) camera-frame points of a depth map (z-depth or range, ``depth_kind``) along
    ``rays`` (H, W, 3); NaN where there is no surface (depth 0) or no ray."""
    d = np.where(depth > 0, depth.astype(np.float64), np.nan)
    if depth_kind == fmt.DEPTH_KIND_Z:
        with np.errstate(invalid="ignore", divide="ignore"):
            return rays * (d / rays[..., 2])[..., None]
    if depth_kind == fmt.DEPTH_KIND_RANGE:
        return rays * d[..., None]
    raise ValueError(f"depth_kind must be one of {fmt.DEPTH_KINDS}, got {depth_kind!r}")


def point_depth(X, depth_kind: str):
    """What a depth map of ``depth_kind`` stores for camera-frame points X (..., 3): z or range.
    X may be a numpy array or a torch tensor (on any device): only indexing, ``**`` and ``sum``
    are used; for numpy arrays ``(X ** 2).sum(-1) ** 0.5`` is ``np.linalg.norm(X, axis=-1)`` to the bit."""
    return X[..., 2] if depth_kind == fmt.DEPTH_KIND_Z else (X ** 2).sum(-1) ** 0.5


def bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """A map (H, W) at continuous pixel positions (u, v) (arrays of one shape; pixel centres at
    integers, positions clamped to the image): the bilinear blend of the four pixel centres
    around each position, and those four values (at (u0, v0), (u0 + 1, v0), (u0, v0 + 1),
    (u0 + 1, v0 + 1)), so that a caller can ask all four to hold something, e.g. a depth map's
    surface, and not blend across an edge against "no surface". The one bilinear sampler of the
    numpy code (flow's occlusion test, endosim.consistency, endosim.check).

    >>> value, corners = bilinear(np.array([[0.0, 1.0], [2.0, 3.0]]), np.array([0.5]), np.array([0.5]))
    >>> float(value[0]), [float(c[0]) for c in corners]
    (1.5, [0.0, 1.0, 2.0, 3.0])
    """
    h, w = img.shape[:2]
    u = np.clip(u, 0, w - 1)
    v = np.clip(v, 0, h - 1)
    u0 = np.clip(np.floor(u).astype(np.int64), 0, max(w - 2, 0))
    v0 = np.clip(np.floor(v).astype(np.int64), 0, max(h - 2, 0))
    u1, v1 = np.minimum(u0 + 1, w - 1), np.minimum(v0 + 1, h - 1)
    fu, fv = u - u0, v - v0
    values = (img[v0, u0], img[v0, u1], img[v1, u0], img[v1, u1])
    weights = ((1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv)
    return sum(wt * val for wt, val in zip(weights, values)), values


def forward_flow(depth_i: np.ndarray, depth_j: np.ndarray, pose_i: np.ndarray, pose_j: np.ndarray,
                 K: np.ndarray, lens: lenses.Lens | None = None, depth_kind: str = fmt.DEPTH_KIND_Z,
                 tol: float = OCCLUSION_TOL, rays: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Flow of frame i to frame j, (H, W, 2) float32 pixels (u, then v), and its codes (H, W)
    uint8 (``fmt.OCC_*``; the module docstring). depth (H, W) of ``depth_kind``, poses (4, 4)
    camera-to-world, K and ``lens`` (default the pinhole of K) the camera of both frames;
    ``rays``: :func:`pixel_rays` of that camera, if already made."""
    lens = lens if lens is not None else lenses.Lens()
    h, w = depth_i.shape
    if rays is None:
        rays = pixel_rays(K, lens, (w, h))
    T_j_i = relative_pose(pose_j, pose_i)
    X_j = back_project(depth_i, rays, depth_kind) @ T_j_i[:3, :3].T + T_j_i[:3, 3]
    surface = np.isfinite(X_j).all(axis=-1)
    uv = lenses.project_rays(np.where(surface[..., None], X_j, [0.0, 0.0, 1.0]), K, lens)
    projected = surface & np.isfinite(uv).all(axis=-1)
    uv = np.where(projected[..., None], uv, 0.0)
    grid = lenses.pixel_centres((w, h))
    flow = np.where(projected[..., None], uv - grid, 0.0)

    u, v = uv[..., 0], uv[..., 1]
    inside = projected & (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5)
    seen, values = bilinear(depth_j.astype(np.float64), u, v)
    shows_surface = np.logical_and.reduce([val > 0 for val in values])
    with np.errstate(invalid="ignore"):
        d_w = point_depth(np.where(projected[..., None], X_j, 1.0), depth_kind)
        agrees = np.abs(seen - d_w) <= tol * d_w

    codes = np.full((h, w), fmt.OCC_OCCLUDED, np.uint8)
    codes[inside & shows_surface & agrees] = fmt.OCC_VALID
    codes[~(inside & shows_surface)] = fmt.OCC_OUT_OF_VIEW
    codes[~(depth_i > 0)] = fmt.OCC_NO_SURFACE
    return flow.astype(np.float32), codes


def write_motion_channels(folder, channels: tuple[str, ...], poses: np.ndarray, K: np.ndarray,
                          lens: lenses.Lens, depth_kind: str, width: int, height: int,
                          boundary=lambda: None) -> int:
    """Write the flow and occlusion files (those of ``channels``) that ``folder``
    (an endosim.writer.SequenceFolder) lacks, from the depth files it holds; returns how many
    frames were written. ``boundary`` is called between frames (Ctrl-C, endosim.interrupts)."""
    wanted = [c for c in channels if c in (fmt.FLOW, fmt.OCCLUSION)]
    if not wanted:
        return 0
    rays = pixel_rays(K, lens, (width, height))
    done = 0
    for i in range(fmt.channel_frames(fmt.FLOW, len(poses))):
        if folder.has_motion(i, tuple(wanted)):
            continue
        depth_i, depth_j = (fmt.read_depth(folder.path, k, height, width) for k in (i, i + 1))
        flow, codes = forward_flow(depth_i, depth_j, poses[i], poses[i + 1], K, lens, depth_kind, rays=rays)
        folder.write_motion(i, flow if fmt.FLOW in wanted else None, codes if fmt.OCCLUSION in wanted else None)
        done += 1
        boundary()
    return done
