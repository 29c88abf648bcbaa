"""TSDF fusion of a sequence's depth and poses into a mesh, scored against the true surface.

``fuse(seq, out)`` writes ``out/mesh.ply`` (world frame, mm), and where a reference surface is
known also ``out/recon.json`` and ``out/recon.png`` (the reconstruction coloured by its error).

Fusion (docs/reconstruction.md): a dense voxel grid over the bounding box of every frame's
back-projected depth, plus the truncation distance T. Each frame updates the voxels inside the
bounding box of its points and its camera centre (every voxel it can see lies there): a voxel's
centre is projected into the frame (nearest pixel) through the sequence's camera (K, or K with
meta.json's wide-angle lens model), its projective signed distance is ``sdf = depth(u, v) - z``,
z the voxel's depth of the sequence's kind (z-depth, or range along the ray for a "range"
sequence); voxels with ``sdf >= -T`` get ``min(1, sdf / T)`` averaged in with weight 1 (voxels
further behind the surface are left alone, so the back of a fold is not carved by its front).
Written in torch, so ``device="cuda"`` runs on a GPU. The surface is the zero set of the
averaged TSDF, meshed by naive surface nets (one vertex per grid cube crossed by the surface, at
the mean of the crossings on its edges; one quad per crossed grid edge); this needs no
marching-cubes table and no extra package.

Scoring, when the surface is known (the simulator's ``mesh.ply`` in the sequence, or in the
reference sequence of a predicted one): points are sampled uniformly on both surfaces. The
reference is restricted to the part the frames saw: a reference point is *seen* when, in at
least one of up to 100 evenly spaced frames of the reference sequence (its poses and camera), it
projects inside the image (where the camera has a pixel for it) and its depth (of the
reference's kind) is within max(1 mm, 2% of it) of the reference depth at that pixel (the
rendered depth is the ray-cast of the mesh). For a predicted
sequence the reference is the sequence it was predicted from, so the depth being scored never
decides what was seen. A splatted z-buffer of the samples was tried instead and let hidden points
through its holes (recall 0.92 instead of 1.00 on a 200-frame oracle); a reference without depth
maps is therefore not scored. Accuracy:
distances from reconstruction points to the (whole) reference surface; completeness: from seen
reference points to the reconstruction; both as mean and median (mm). F-score at 1, 2 and 5 mm:
2 P R / (P + R) with P the fraction of reconstruction points within the threshold and R that of
seen reference points.

A predicted sequence (``endosim predict`` on a sequence with ground truth: meta.json
``source.predicted_by.reference``, or ``reference=``) is first brought into the reference's
frame: Sim(3) by Umeyama on the camera centres of the same source frames (train.metrics.umeyama),
and its depth is multiplied by the same scale before fusing. recon.json records both.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from endosim import EndosimError, ParameterError, channels, format as fmt
from endosim.atomic import atomic_path
from endosim.channels import Camera
from train.options import ALIGNMENTS

__all__ = [
    "ALIGNMENTS", "integrate", "surface_nets", "seen_points", "FAR_MM", "FAR_GRID_MM", "nearest_distances", "Samples",
    "score", "error_figure", "align_to_reference", "fuse",
]

THRESHOLDS_MM = (1.0, 2.0, 5.0)
MAX_VOXELS = 200_000_000
VISIBILITY_FRAMES = 100
SAMPLE_SPACING_MM = 0.2          # about one sample per (0.2 mm)^2 of surface
MAX_SAMPLES = 2_000_000


def _backproject(depth: np.ndarray, camera: Camera, P: np.ndarray, step: int = 1) -> np.ndarray:
    """World points (N, 3) of the valid pixels of one frame (every step-th pixel)."""
    h, w = depth.shape
    rays = camera.rays((w, h))[::step, ::step]
    Xc = channels.back_project(depth[::step, ::step], rays, camera.depth_kind).reshape(-1, 3)
    Xc = Xc[np.isfinite(Xc).all(axis=1)]
    return Xc @ P[:3, :3].T + P[:3, 3]


def _pixels(Xc: torch.Tensor, camera: Camera) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Camera-frame points (N, 3) -> nearest pixel (u, v) (N,) long and whether the camera has a
    pixel for each point; a pinhole in torch (on any device), a lens through endosim.lens."""
    if camera.lens.is_pinhole:
        K = torch.as_tensor(camera.K, dtype=Xc.dtype, device=Xc.device)
        z = Xc[:, 2]
        zs = z.clamp(min=1e-9)
        u = torch.round(K[0, 0] * Xc[:, 0] / zs + K[0, 1] * Xc[:, 1] / zs + K[0, 2]).long()
        v = torch.round(K[1, 1] * Xc[:, 1] / zs + K[1, 2]).long()
        return u, v, z > 0
    uv = torch.as_tensor(camera.project(Xc.cpu().numpy()), device=Xc.device)
    ok = torch.isfinite(uv).all(dim=1)
    uv = torch.round(torch.nan_to_num(uv, nan=-1.0)).long()
    return uv[:, 0], uv[:, 1], ok


def integrate(depths: list[np.ndarray], poses: np.ndarray, camera: Camera, voxel: float, trunc: float,
              device: str = "cpu"):
    """TSDF of the frames -> (tsdf (nx, ny, nz) float32, weight (nx, ny, nz), origin (3,) mm):
    voxel (i, j, k) is centred at origin + voxel * (i, j, k)."""
    points = [_backproject(d, camera, P, 4) for d, P in zip(depths, poses)]
    if not any(len(p) for p in points):
        raise EndosimError("no valid depth in any frame: nothing to fuse")
    allp = np.concatenate([p for p in points if len(p)])
    lo, hi = allp.min(0) - trunc - voxel, allp.max(0) + trunc + voxel
    dims = np.ceil((hi - lo) / voxel).astype(int) + 1
    if np.prod(dims.astype(np.float64)) > MAX_VOXELS:
        raise ParameterError("voxel", f"{voxel:g}: the grid would be {dims[0]}x{dims[1]}x{dims[2]} voxels "
                           f"over {np.round(hi - lo).astype(int).tolist()} mm; choose a larger voxel")
    dev = torch.device(device)
    tsdf = torch.ones(tuple(dims), dtype=torch.float32, device=dev)
    weight = torch.zeros(tuple(dims), dtype=torch.float32, device=dev)
    for depth, P, pts in zip(depths, poses, points):
        if not len(pts):
            continue
        box = np.concatenate([pts, P[None, :3, 3]])
        a = np.clip(np.floor((box.min(0) - trunc - lo) / voxel).astype(int), 0, dims - 1)
        b = np.clip(np.ceil((box.max(0) + trunc - lo) / voxel).astype(int) + 1, 1, dims)
        axes = [torch.arange(a[i], b[i], device=dev, dtype=torch.float64) * voxel + lo[i] for i in range(3)]
        X = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1).reshape(-1, 3)
        R = torch.as_tensor(P[:3, :3], device=dev)
        t = torch.as_tensor(P[:3, 3], device=dev)
        Xc = (X - t) @ R                                  # R^T (X - t), row vectors
        u, v, ok = _pixels(Xc, camera)
        z = camera.depth_of(Xc)
        h, w = depth.shape
        ok &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
        D = torch.as_tensor(depth, device=dev, dtype=torch.float64)
        d = torch.zeros_like(z)
        d[ok] = D[v[ok], u[ok]]
        sdf = d - z
        ok &= (d > 0) & (sdf >= -trunc)
        value = (sdf / trunc).clamp(max=1.0).float()
        sl = tuple(slice(int(a[i]), int(b[i])) for i in range(3))
        F, W = tsdf[sl].reshape(-1).clone(), weight[sl].reshape(-1).clone()
        F[ok] = (F[ok] * W[ok] + value[ok]) / (W[ok] + 1)
        W[ok] += 1
        shape = tuple(int(b[i] - a[i]) for i in range(3))
        tsdf[sl], weight[sl] = F.reshape(shape), W.reshape(shape)
    return tsdf.cpu().numpy(), weight.cpu().numpy(), lo


def surface_nets(tsdf: np.ndarray, weight: np.ndarray, origin: np.ndarray, voxel: float):
    """Zero set of tsdf where weight > 0 -> (vertices (V, 3) mm, triangles (F, 3)), oriented
    with normals towards positive tsdf (the cameras' side)."""
    valid = weight > 0
    dims = np.array(tsdf.shape)
    cube_dims = dims - 1
    contributions, points, edges = [], [], []
    for a in range(3):
        lo_sl = [slice(None)] * 3
        hi_sl = [slice(None)] * 3
        lo_sl[a], hi_sl[a] = slice(0, -1), slice(1, None)
        F0, F1 = tsdf[tuple(lo_sl)], tsdf[tuple(hi_sl)]
        cross = valid[tuple(lo_sl)] & valid[tuple(hi_sl)] & ((F0 < 0) != (F1 < 0))
        idx = np.argwhere(cross)                         # (E, 3) lower end of each crossed edge
        f0, f1 = F0[cross], F1[cross]
        t = f0 / (f0 - f1)
        p = idx.astype(np.float64)
        p[:, a] += t
        b, c = (a + 1) % 3, (a + 2) % 3
        quad = []
        for db, dc in ((-1, -1), (0, -1), (0, 0), (-1, 0)):
            cube = idx.copy()
            cube[:, b] += db
            cube[:, c] += dc
            quad.append(cube)
        quad = np.stack(quad, axis=1)                    # (E, 4, 3)
        inside = ((quad >= 0) & (quad < cube_dims)).all(axis=(1, 2))
        for k in range(4):
            cube = quad[:, k]
            ok = ((cube >= 0) & (cube < cube_dims)).all(axis=1)
            contributions.append(np.ravel_multi_index(cube[ok].T, cube_dims))
            points.append(p[ok])
        lin = np.stack([np.ravel_multi_index(quad[inside, k].T, cube_dims) if inside.any()
                        else np.zeros(0, np.int64) for k in range(4)], axis=1)
        flip = f0[inside] > 0
        lin[flip] = lin[flip][:, ::-1]
        edges.append(lin)
    ids = np.concatenate(contributions) if contributions else np.zeros(0, np.int64)
    if ids.size == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    cubes, inverse = np.unique(ids, return_inverse=True)
    sums = np.zeros((len(cubes), 3))
    np.add.at(sums, inverse, np.concatenate(points))
    counts = np.bincount(inverse, minlength=len(cubes))
    vertices = origin + voxel * (sums / counts[:, None])
    quads = np.searchsorted(cubes, np.concatenate(edges))
    faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return vertices, faces


def _sample(vertices: np.ndarray, faces: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3), unit normals of their faces (N, 3)) sampled uniformly on the surface."""
    import trimesh
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    n = int(min(MAX_SAMPLES, max(1000, mesh.area / SAMPLE_SPACING_MM ** 2)))
    points, face = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return points, mesh.face_normals[face]


def seen_points(points: np.ndarray, seq: fmt.Sequence, frames: list[int]) -> np.ndarray:
    """(N,) bool: which of the reference surface's sample points some of ``frames`` of the
    reference ``seq`` saw. A point inside the image, where the camera has a pixel for it, is seen
    where its depth (z or range, as the sequence stores) is within max(1 mm, 2% of it) of the
    reference depth at its pixel (the renderer's depth is the ray-cast of the mesh). The
    reference must have depth maps."""
    seen = np.zeros(len(points), bool)
    picks = np.unique(np.linspace(0, len(frames) - 1, min(len(frames), VISIBILITY_FRAMES)).astype(int))
    camera = Camera.of(seq)
    for i in (frames[k] for k in picks):
        P = seq.poses[i]
        Xc = torch.from_numpy((points - P[:3, 3]) @ P[:3, :3])
        u, v, front = (a.numpy() for a in _pixels(Xc, camera))
        z = camera.depth_of(Xc).numpy()
        ok = np.flatnonzero(front & (u >= 0) & (u < seq.width) & (v >= 0) & (v < seq.height))
        zk = z[ok]
        d = seq.depth(i)[v[ok], u[ok]]
        seen[ok[(d > 0) & (np.abs(d - zk) <= np.maximum(1.0, 0.02 * zk))]] = True
    return seen


# Distances up to FAR_MM (twice the largest F-score threshold) are exact. Beyond it a kd-tree
# search on a dense surface is slow (a point in the lumen is nearly equidistant from the whole
# wall: ~10 ms a query, and a poor prediction's fusion has millions of such points, >300 s);
# those are measured to one sample per FAR_GRID_MM voxel of the surface instead, which is at
# most FAR_GRID_MM * sqrt(3) = 0.87 mm too long (measured +0.2 % at 42 mm).
FAR_MM = 10.0
FAR_GRID_MM = 0.5


def _voxel_subsample(points: np.ndarray, grid: float) -> np.ndarray:
    """One point of ``points`` per occupied voxel of side ``grid`` (the first in order)."""
    k = np.floor(points / grid).astype(np.int64)
    k -= k.min(axis=0)
    span = k.max(axis=0) + 1
    _, first = np.unique((k[:, 0] * span[1] + k[:, 1]) * span[2] + k[:, 2], return_index=True)
    return points[np.sort(first)]


def nearest_distances(points: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """(M,) distance of each query to its nearest point: exact below FAR_MM, beyond it to the
    FAR_GRID_MM voxel subsample (see FAR_MM)."""
    from scipy.spatial import cKDTree
    d = cKDTree(points).query(queries, workers=1, distance_upper_bound=FAR_MM)[0]
    far = ~np.isfinite(d)
    if far.any():
        d[far] = cKDTree(_voxel_subsample(points, FAR_GRID_MM)).query(queries[far], workers=1)[0]
    return d


@dataclass(frozen=True)
class Samples:
    """What error_figure draws: sample points (N, 3) with their face normals (N, 3)."""
    reference: np.ndarray            # the seen part of the reference surface
    reference_normals: np.ndarray
    reconstruction: np.ndarray
    reconstruction_normals: np.ndarray
    distance: np.ndarray             # (N,) of each reconstruction point to the reference, mm


def score(rec_v: np.ndarray, rec_f: np.ndarray, ref_mesh_path: Path, ref_seq: fmt.Sequence,
          frames: list[int]) -> tuple[dict, Samples]:
    """Accuracy, completeness and F-scores (module docstring) -> (numbers, the samples)."""
    import trimesh
    ref = trimesh.load(ref_mesh_path, process=False, force="mesh")
    ref_pts, ref_n = _sample(np.asarray(ref.vertices), np.asarray(ref.faces), seed=1)
    seen = seen_points(ref_pts, ref_seq, frames)
    if not seen.any():
        raise EndosimError(f"{ref_mesh_path}: no point of the reference surface is seen by the frames")
    if len(rec_f) == 0:
        raise EndosimError("the fusion produced an empty mesh: nothing to score")
    rec_pts, rec_n = _sample(rec_v, rec_f, seed=2)
    d_acc = nearest_distances(ref_pts, rec_pts)
    d_comp = nearest_distances(rec_pts, ref_pts[seen])
    out = {"accuracy_mean_mm": float(d_acc.mean()), "accuracy_median_mm": float(np.median(d_acc)),
           "completeness_mean_mm": float(d_comp.mean()), "completeness_median_mm": float(np.median(d_comp)),
           "reference_points": int(len(ref_pts)), "seen_reference_points": int(seen.sum()),
           "reconstruction_points": int(len(rec_pts)), "fscore": {},
           "far_mm": FAR_MM, "far_grid_mm": FAR_GRID_MM}
    for tau in THRESHOLDS_MM:
        p, r = float((d_acc < tau).mean()), float((d_comp < tau).mean())
        out["fscore"][f"{tau:g}mm"] = {"precision": p, "recall": r,
                                       "f": 0.0 if p + r == 0 else 2 * p * r / (p + r)}
    return out, Samples(ref_pts[seen], ref_n[seen], rec_pts, rec_n, d_acc)


def error_figure(samples: Samples, png: Path, title: str) -> None:
    """The seen reference surface beside the reconstruction, seen along the reference's thinnest
    principal axis: points drawn far to near, shaded by |normal . view| (a headlight); the
    reconstruction coloured by its distance to the reference."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ref = samples.reference
    centre = ref.mean(axis=0)
    _, _, axes_ = np.linalg.svd(ref[:: max(1, len(ref) // 20000)] - centre, full_matrices=False)
    u, v, view = axes_                                       # principal axes; view: the thinnest
    rng = np.random.default_rng(0)
    fig, panels = plt.subplots(1, 2, figsize=(10, 4.6))
    colour = matplotlib.colors.LinearSegmentedColormap.from_list("error", ["#f4e6df", "#e0492b", "#5c0a0a"])
    for ax, points, normals, dist, name in (
            (panels[0], samples.reference, samples.reference_normals, None, "reference (the part the frames saw)"),
            (panels[1], samples.reconstruction, samples.reconstruction_normals, samples.distance,
             "fused, coloured by distance to the reference")):
        pick = rng.permutation(len(points))[:150_000]
        p, n = points[pick] - centre, normals[pick]
        order = np.argsort(p @ view)[::-1] if np.median(p @ view) < 0 else np.argsort(p @ view)
        shade = 0.25 + 0.75 * np.abs(n @ view)
        if dist is None:
            rgb = shade[:, None] * [0.85, 0.6, 0.55]
        else:       # light for no error, dark red at the largest threshold (5 mm) and beyond
            rgb = shade[:, None] * colour(np.clip(dist[pick] / THRESHOLDS_MM[-1], 0, 1))[:, :3]
        ax.set_facecolor("0.15")
        ax.scatter((p @ u)[order], (p @ v)[order], c=np.clip(rgb[order], 0, 1), s=1.0, linewidths=0)
        ax.set_title(name, fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xticks([])
        ax.set_yticks([])
    sm = plt.cm.ScalarMappable(cmap=colour, norm=plt.Normalize(0, THRESHOLDS_MM[-1]))
    fig.colorbar(sm, ax=panels, fraction=0.03, label="distance to reference (mm)")
    fig.suptitle(title, fontsize=9)
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)


def align_to_reference(seq: fmt.Sequence, ref: fmt.Sequence, frames: list[int], align: str = "sim3") -> dict:
    """Sim(3) (``align="sim3"``) or SE(3) (``"se3"``: scale 1, so a metric prediction's scale
    error stays in the score) taking the predicted camera centres onto the reference ones of the
    same frames."""
    from train.metrics import DegenerateAlignment, umeyama
    a, b = seq.poses[:, :3, 3], ref.poses[frames, :3, 3]
    with_scale = align == "sim3"
    degenerate = False
    try:
        s, R, t = umeyama(a, b, with_scale=with_scale)
    except DegenerateAlignment:
        s, R, t = umeyama(a, b, with_scale=with_scale, degenerate="minimal")
        degenerate = True
    rmse = float(np.sqrt(np.mean(np.sum((s * a @ R.T + t - b) ** 2, axis=1))))
    method = ("Umeyama Sim(3) on camera centres (train.metrics.umeyama); depth multiplied by the same "
              "scale before fusing" if with_scale else
              "Umeyama SE(3) on camera centres (train.metrics.umeyama, scale 1); depth as predicted")
    return {"scale": float(s), "rotation": R.tolist(), "translation_mm": t.tolist(), "rmse_mm": rmse,
            "degenerate": degenerate, "frames": len(frames), "align": align, "method": method}


def _check_arguments(align: str, voxel: float, trunc: float | None, device: str) -> float:
    """Refuse a bad --align, --voxel-mm, --trunc-mm or --device; returns the truncation (3
    voxels unless given)."""
    if align not in ALIGNMENTS:
        raise ParameterError("align", f"must be one of {', '.join(ALIGNMENTS)}, got {align!r}")
    if not (np.isfinite(voxel) and voxel > 0):
        raise ParameterError("voxel", f"must be a positive number, got {voxel}")
    trunc = 3.0 * voxel if trunc is None else trunc
    if not (np.isfinite(trunc) and trunc >= voxel):
        raise ParameterError("trunc", f"must be at least the voxel size {voxel:g}, got {trunc}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ParameterError("device", f"{device}: CUDA is not available on this machine")
    return trunc


def _reference_of(seq: fmt.Sequence, data: Path, reference: str | Path | None,
                  align: str) -> tuple[fmt.Sequence, list[int], dict | None]:
    """(the sequence that scores the fusion, its frames that ``seq``'s frames are, the alignment
    into its frame or None): the given reference, or the one a predicted sequence names, or
    ``seq`` itself; a reference other than ``seq`` is aligned to (align_to_reference)."""
    by = seq.meta.get("source", {}).get("predicted_by") if isinstance(seq.meta.get("source"), dict) else None
    reference = reference or (by or {}).get("reference")
    frames = list(range(len(seq)))
    if reference is None:
        return seq, frames, None
    ref_seq = fmt.read_sequence(reference)
    if by is not None:
        frames = [int(i) for i in by["source_frames"]]
    if len(frames) != len(seq) or max(frames) >= len(ref_seq):
        raise EndosimError(f"{reference}: does not hold the {len(seq)} source frames of {data}")
    if not ref_seq.has_poses:
        raise EndosimError(f"{reference}: has no poses to align to")
    if Path(reference).resolve() == data.resolve():
        return ref_seq, frames, None
    if align == "se3" and seq.depth_unit == fmt.DEPTH_UNIT_RELATIVE:
        raise EndosimError(f"{data}: depth is relative (up to scale), so --align se3 cannot "
                           "fuse it at its own scale; use --align sim3")
    return ref_seq, frames, align_to_reference(seq, ref_seq, frames, align)


def _aligned(seq: fmt.Sequence, alignment: dict | None) -> tuple[np.ndarray, list[np.ndarray]]:
    """(poses, depth maps) of ``seq`` carried into the reference's frame by the alignment (its
    rotation and translation on the poses, its scale on both); as they are without one."""
    poses = seq.poses.copy()
    scale = 1.0
    if alignment is not None:
        scale = alignment["scale"]
        R, t = np.asarray(alignment["rotation"]), np.asarray(alignment["translation_mm"])
        poses[:, :3, :3] = R @ poses[:, :3, :3]
        poses[:, :3, 3] = scale * poses[:, :3, 3] @ R.T + t
    return poses, [seq.depth(i) * np.float32(scale) for i in range(len(seq))]


def _score_into(result: dict, vertices: np.ndarray, faces: np.ndarray, seq: fmt.Sequence, ref_seq: fmt.Sequence,
                frames: list[int], aligned: bool, data: Path, out: Path) -> None:
    """Score the mesh against the reference's mesh where that is known and in mm (or aligned):
    the numbers into ``result``, the error figure into out/recon.png; else a note why not."""
    if not aligned and seq.depth_unit == fmt.DEPTH_UNIT_RELATIVE:
        result["note"] = "depth is relative and no reference was given: the mesh is up to scale"
    mesh_ref = ref_seq.mesh_path
    if ref_seq.has_mesh and not ref_seq.has_depth:
        result["note"] = f"{ref_seq.path}: has a mesh but no depth maps to tell what was seen: not scored"
    elif ref_seq.has_mesh and (seq.depth_unit == fmt.DEPTH_UNIT_MM or aligned):
        numbers, samples = score(vertices, faces, mesh_ref, ref_seq, frames)
        result["reference_mesh"] = str(mesh_ref.resolve())
        result["score"] = numbers
        f2 = numbers["fscore"]["2mm"]["f"]
        error_figure(samples, out / "recon.png", f"{data.name}: F-score at 2 mm {f2:.3f}, accuracy "
                     f"median {numbers['accuracy_median_mm']:.2f} mm, completeness median "
                     f"{numbers['completeness_median_mm']:.2f} mm")


def fuse(data: str | Path, out: str | Path, voxel: float = 1.0, trunc: float | None = None,
         reference: str | Path | None = None, device: str = "cpu", align: str = "sim3") -> dict:
    """Fuse the sequence ``data`` into ``out/mesh.ply``; score it when a surface is known.
    ``align``: how a predicted sequence is put into its reference's frame (align_to_reference)."""
    t0 = time.perf_counter()
    trunc = _check_arguments(align, voxel, trunc, device)
    data, out = Path(data), Path(out)
    seq = fmt.read_sequence(data)
    if not seq.has_depth or not seq.has_poses:
        raise EndosimError(f"{data}: has no depth or no poses (meta.json declares none); fuse needs both")
    ref_seq, frames, alignment = _reference_of(seq, data, reference, align)
    poses, depths = _aligned(seq, alignment)
    tsdf, weight, origin = integrate(depths, poses, Camera.of(seq), voxel, trunc, device)
    vertices, faces = surface_nets(tsdf, weight, origin, voxel)
    if len(faces) == 0:
        raise EndosimError(f"{data}: the fusion found no surface (try a larger --trunc-mm)")
    out.mkdir(parents=True, exist_ok=True)
    fmt.write_mesh(out, vertices, faces)
    result = {"sequence": str(data.resolve()), "frames": len(seq), "voxel_mm": voxel, "trunc_mm": trunc,
              "grid": list(tsdf.shape), "origin_mm": origin.tolist(), "vertices": int(len(vertices)),
              "triangles": int(len(faces)), "depth_unit": seq.depth_unit,
              "fusion": "projective TSDF in torch, surface nets (train/fuse.py)", "alignment": alignment}
    _score_into(result, vertices, faces, seq, ref_seq, frames, alignment is not None, data, out)
    result["seconds"] = time.perf_counter() - t0
    from train.results import json_text
    with atomic_path(out / "recon.json") as tmp:
        tmp.write_text(json_text(result))
    return result
