"""Multi-view stereo on the CPU (torch): dense depth for every frame of a posed pinhole sequence,
then fused into a mesh, as the paper's references were made (docs/sfm.md "Dense depth").

**Plane sweep** (Collins 1996; the fronto-parallel form of Gallup et al. 2007): for a reference
frame, ``planes`` depths spaced evenly in inverse depth between ``lo`` and ``hi`` (from the frame's
sparse SfM depth). At each, every source frame is warped into the reference view through that
plane (``train.geometry.warp``, the trainer's warp, bilinear) and compared with the reference by
zero-mean normalised cross-correlation over a ``window`` x ``window`` patch; the plane's cost is
the mean of the ``best`` lowest (1 - NCC) over the sources, so a source that does not see the
pixel (occlusion, out of view) does not decide it. Each pixel takes the least-cost plane, refined
by a parabola through its neighbours' costs (in inverse depth). Pixels are dropped where the
patch has no texture (its standard deviation below ``min_std`` of the 0..1 image), where the best
cost exceeds ``max_cost``, and at the ends of the sweep.

**Geometric filter** (the consistency check of Schoenberger et al. 2016 and MVSNet's fusion): a
reference pixel's depth is kept when, for at least ``min_consistent`` of its sources, projecting
it into the source, taking the source's own depth there (bilinear) and projecting that point
back lands within ``max_reproj_px`` of the pixel with a depth within ``max_rel_depth`` of its own.

Sources: for each frame the ``sources`` nearest registered frames (by index, alternately before
and after) whose camera centre is at least ``min_baseline`` of the frame's median depth away,
so the rays cross at an angle of a few degrees.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F

from endosim import EndosimError
from train.geometry import backproject, project, transform_points, warp

__all__ = ["MvsSettings", "gray", "choose_sources", "sweep", "consistent", "dense_depths", "fused_mesh"]


@dataclass(frozen=True)
class MvsSettings:
    planes: int = 48
    window: int = 7
    sources: int = 4
    best: int = 2
    min_baseline: float = 0.08        # baseline / median depth: rays about 4.6 degrees apart
    min_std: float = 0.01
    max_cost: float = 0.5             # 1 - NCC: NCC above 0.5
    min_consistent: int = 2
    max_reproj_px: float = 1.0
    max_rel_depth: float = 0.01

    def record(self) -> dict:
        return asdict(self)


def gray(rgb: np.ndarray) -> torch.Tensor:
    """(H, W) float32 in 0..1, the mean of the channels."""
    return torch.from_numpy(rgb.astype(np.float32).mean(axis=2) / 255.0)


def choose_sources(poses: np.ndarray, median_depth: np.ndarray, settings: MvsSettings) -> list[list[int]]:
    """Per frame, the indices of its source frames (see the module docstring)."""
    n, out = len(poses), []
    centres = poses[:, :3, 3]
    for r in range(n):
        far = np.linalg.norm(centres - centres[r], axis=1) >= settings.min_baseline * median_depth[r]
        before = [k for k in range(r - 1, -1, -1) if far[k]]
        after = [k for k in range(r + 1, n) if far[k]]
        chosen = []
        while len(chosen) < settings.sources and (before or after):
            for side in (before, after):
                if side and len(chosen) < settings.sources:
                    chosen.append(side.pop(0))
        out.append(chosen)
    return out


def _box(x: torch.Tensor, window: int) -> torch.Tensor:
    """Mean over window x window patches (edges: over the part inside), separably: two 1-D pools."""
    pad = window // 2
    x = F.avg_pool2d(x, (window, 1), stride=1, padding=(pad, 0), count_include_pad=False)
    return F.avg_pool2d(x, (1, window), stride=1, padding=(0, pad), count_include_pad=False)


def _ncc(a: torch.Tensor, b: torch.Tensor, window: int) -> torch.Tensor:
    """Zero-mean NCC over window x window patches; a, b (S, 1, H, W)."""
    ma, mb = _box(a, window), _box(b, window)
    va, vb = (_box(a * a, window) - ma * ma).clamp(min=0), (_box(b * b, window) - mb * mb).clamp(min=0)
    return (_box(a * b, window) - ma * mb) / torch.sqrt(va * vb + 1e-10)


def sweep(ref: torch.Tensor, srcs: torch.Tensor, T_src_ref: torch.Tensor, K: torch.Tensor,
          lo: float, hi: float, settings: MvsSettings) -> torch.Tensor:
    """(H, W) depth of the reference frame (0 where dropped). ref (H, W), srcs (S, H, W),
    T_src_ref (S, 4, 4) maps reference-frame points into each source frame.

    The plane at depth d maps reference pixel x to the source pixel of K (R K^-1 x d + t): with
    A = K R K^-1 x and b = K t computed once, each plane costs one multiply-add per pixel before
    the bilinear sampling (grid_sample, align_corners=True: pixel centre u at u, as train.geometry.warp)."""
    S, (H, W) = len(srcs), ref.shape
    inv = torch.linspace(1.0 / lo, 1.0 / hi, settings.planes, dtype=torch.float64)
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    pix = torch.stack([u, v, torch.ones_like(u)]).reshape(3, -1)
    Kinv = torch.linalg.inv(K)
    A = K @ T_src_ref[:, :3, :3] @ Kinv @ pix                       # (S, 3, HW)
    b = K @ T_src_ref[:, :3, 3:]                                    # (S, 3, 1)
    a = ref[None, None].expand(S, 1, H, W)
    cost = torch.empty(settings.planes, H, W)
    best = min(settings.best, S)
    scale = torch.tensor([2.0 / max(W - 1, 1), 2.0 / max(H - 1, 1)])[None, :, None]
    for p in range(settings.planes):
        q = A * float(1.0 / inv[p]) + b
        z = q[:, 2:]
        uv = q[:, :2] / z.clamp(min=1e-6)
        inside = (z[:, 0] > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
        grid = (uv.clamp(-2.0, max(W, H) + 1.0) * scale - 1.0).permute(0, 2, 1).reshape(S, H, W, 2)
        warped = F.grid_sample(srcs[:, None], grid, mode="bilinear", padding_mode="zeros", align_corners=True)
        ncc = _ncc(a, warped, settings.window)[:, 0]
        c = torch.where(inside.reshape(S, H, W), 1.0 - ncc, torch.full_like(ncc, 2.0))
        cost[p] = c.sort(dim=0).values[:best].mean(dim=0) if best < S else c.mean(dim=0)
    c_min, k = cost.min(dim=0)
    inner = (k > 0) & (k < settings.planes - 1)
    kk = k.clamp(1, settings.planes - 2)
    c0, c2 = cost.gather(0, (kk - 1)[None])[0], cost.gather(0, (kk + 1)[None])[0]
    denom = c0 - 2 * c_min + c2
    offset = torch.where(denom > 1e-9, 0.5 * (c0 - c2) / denom, torch.zeros_like(denom)).clamp(-0.5, 0.5)
    step = float(inv[1] - inv[0])
    inv_best = inv[0].item() + (k.double() + offset.double()) * step
    r = ref[None, None]
    std = (_box(r * r, settings.window) - _box(r, settings.window) ** 2).clamp(min=0).sqrt()[0, 0]
    keep = inner & (c_min <= settings.max_cost) & (std >= settings.min_std)
    return torch.where(keep, (1.0 / inv_best).float(), torch.zeros_like(c_min))


def consistent(depths: torch.Tensor, r: int, sources: list[int], T: dict[int, np.ndarray], K: torch.Tensor,
               settings: MvsSettings) -> torch.Tensor:
    """(H, W) bool: frame r's depth agrees with at least min_consistent of its sources' depths.
    T[s] maps frame r's points into frame s."""
    H, W = depths.shape[1:]
    d_r = depths[r][None, None].double()
    count = torch.zeros(H, W, dtype=torch.int32)
    Kd = K[None].double()
    pix = backproject(torch.ones_like(d_r), Kd)                 # (1, 3, H, W), z = 1
    uv_r = (Kd[0] @ pix.reshape(3, -1)).reshape(3, H, W)[:2]
    for s in sources:
        T_sr = torch.from_numpy(T[s])[None]
        d_s_at, valid = warp(depths[s][None, None].double(), d_r, T_sr, Kd)
        X_s = transform_points(T_sr, backproject(d_r, Kd))
        uv_s, _ = project(X_s, Kd)
        # the source's point at that pixel, back in frame r
        rays_s = torch.linalg.inv(Kd[0]) @ torch.cat([uv_s[0].reshape(2, -1),
                                                      torch.ones(1, H * W, dtype=torch.float64)])
        X_back = (torch.linalg.inv(T_sr[0])[:3, :3] @ (rays_s * d_s_at.reshape(1, -1))
                  + torch.linalg.inv(T_sr[0])[:3, 3:])
        uv_back = (Kd[0] @ X_back)
        z_back = uv_back[2].reshape(H, W)
        uv_back = (uv_back[:2] / uv_back[2:].clamp(min=1e-9)).reshape(2, H, W)
        ok = (valid[0, 0] & (d_s_at[0, 0] > 0) & (z_back > 0)
              & (torch.linalg.norm(uv_back - uv_r, dim=0) <= settings.max_reproj_px)
              & ((z_back - d_r[0, 0]).abs() <= settings.max_rel_depth * d_r[0, 0]))
        count += ok.int()
    return (count >= min(settings.min_consistent, len(sources))) & (depths[r] > 0)


def dense_depths(rgbs: list[np.ndarray], poses: np.ndarray, K: np.ndarray, sparse: list[np.ndarray],
                 settings: MvsSettings, progress=None) -> tuple[list[np.ndarray], dict]:
    """Filtered plane-sweep depth (H, W) float32 per frame (0 = none), in the poses' unit, and
    what was done. sparse: each frame's sparse depth, which sets its sweep range."""
    n = len(rgbs)
    if n < 2:
        raise EndosimError("multi-view stereo needs at least 2 registered frames")
    ranges = []
    for d in sparse:
        v = d[d > 0]
        ranges.append((0.7 * np.percentile(v, 2), 1.4 * np.percentile(v, 98)) if len(v) >= 5 else None)
    known = [r for r in ranges if r is not None]
    if not known:
        raise EndosimError("no frame has 5 sparse points to set its depth range: no multi-view stereo")
    fallback = (min(r[0] for r in known), max(r[1] for r in known))
    ranges = [r or fallback for r in ranges]
    median = np.array([np.sqrt(lo * hi) for lo, hi in ranges])
    sources = choose_sources(poses, median, settings)
    images = torch.stack([gray(x) for x in rgbs])
    Kt = torch.from_numpy(np.asarray(K, dtype=np.float64)).float()
    inv = np.linalg.inv(poses)
    raw = torch.zeros(n, *images.shape[1:])
    with torch.no_grad():
        for r in range(n):
            if sources[r]:
                T = torch.from_numpy(inv[sources[r]] @ poses[r]).float()
                raw[r] = sweep(images[r], images[sources[r]], T, Kt, *ranges[r], settings)
            if progress is not None:
                progress(1)
        out = []
        for r in range(n):
            T = {s: inv[s] @ poses[r] for s in sources[r]}
            keep = (consistent(raw, r, sources[r], T, Kt, settings) if sources[r]
                    else torch.zeros_like(raw[r], dtype=torch.bool))
            out.append(torch.where(keep, raw[r], torch.zeros_like(raw[r])).numpy().astype(np.float32))
    info = {"method": "plane sweep, NCC, geometric filter (train/mvs.py)", **settings.record(),
            "frames_without_sources": [r for r in range(n) if not sources[r]],
            "raw_fraction": float((raw > 0).float().mean()),
            "kept_fraction": float(np.mean([(d > 0).mean() for d in out]))}
    return out, info


def fused_mesh(rgbs: list[np.ndarray], poses: np.ndarray, K: np.ndarray, sparse: list[np.ndarray],
               settings: MvsSettings, voxel_frac: float = 0.02, progress=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Plane-sweep depth of every frame fused by the project's TSDF (train/fuse.py: integrate,
    surface_nets) into a mesh: (vertices, faces, what was done). The voxel is ``voxel_frac`` of
    the median sparse depth (0.6 mm at the 30 mm of the default stomach), so it is the same in mm
    and in a relative model's units; the truncation is 3 voxels, as `endosim fuse`'s default."""
    from endosim.channels import Camera
    from train.fuse import integrate, surface_nets
    depths, info = dense_depths(rgbs, poses, K, sparse, settings, progress)
    sparse_values = np.concatenate([d[d > 0] for d in sparse])
    voxel = float(voxel_frac * np.median(sparse_values))
    tsdf, weight, origin = integrate(depths, poses, Camera(np.asarray(K, dtype=np.float64)), voxel, 3 * voxel)
    vertices, faces = surface_nets(tsdf, weight, origin, voxel)
    if len(faces) == 0:
        raise EndosimError("the fusion of the multi-view stereo depth found no surface")
    info.update(fusion={"method": "projective TSDF, surface nets (train/fuse.py)", "voxel": voxel,
                        "voxel_frac_of_median_depth": voxel_frac, "trunc": 3 * voxel,
                        "vertices": int(len(vertices)), "triangles": int(len(faces))})
    return vertices, faces, info
