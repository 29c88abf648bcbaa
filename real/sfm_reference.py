"""``endosim sfm SEQ --out REF``: a reference sequence made from SEQ's own frames by structure
from motion (real/sfm.py), as the paper's references were made from the endoscope's frames.

REF holds the registered frames only (in source order, with their source timestamps; the others
are listed in ``source.unregistered`` with a reason), their SfM poses and the sparse depth of
the model: at each pixel where a triangulated point was observed, that point's z-depth (range
along the ray for a fisheye camera), 0 elsewhere. No dense stereo is run (docs/sfm.md).

Scale, one of three:

- ``gt``: the Sim(3) (Umeyama) of the SfM camera centres onto the sequence's true ones, recorded;
  REF is then in the truth's world frame and millimetres;
- ``mm`` (``--scale-mm L``): L is the known distance in mm between the camera centres of the first
  and last registered frames; REF is in mm, its world the first registered camera;
- ``relative``: the model's own units (``depth_unit: relative``), world the first registered camera.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

import endosim
from endosim import EndosimError, format as fmt
from endosim.progress import progress_bar
from endosim.writer import SequenceWriter
from real import sfm

__all__ = [
    "Scale", "SfmReport", "check_request", "fingerprint", "similarity", "transform_poses", "sparse_depth",
    "mesh_depths", "build_reference", "reference_meta",
]

GENERATOR = "endosim sfm"
MAX_DEPTH_MM = fmt.DEFAULT_MAX_DEPTH_MM   # a point farther than the format's limit is an outlier: left out

# align(src, dst) -> (s, R, t) with dst ~ s R src + t: Umeyama's similarity (train.metrics.umeyama)
Aligner = Callable[[np.ndarray, np.ndarray], tuple]
# densify(rgbs, poses, K, sparse depths, progress) -> (vertices, faces, record): multi-view stereo
# fused into a mesh in REF's units (train.mvs.fused_mesh, torch; passed in so real/ stays torch-free)
Densifier = Callable[..., tuple]
DEPTH_BATCH = 8   # poses per ray cast of the fused mesh


@dataclass(frozen=True)
class Scale:
    mode: str                     # "gt", "mm" or "relative"
    mm: float | None = None       # for "mm": the first-to-last camera distance in mm

    def record(self) -> dict:
        return {"mode": self.mode, **({"first_to_last_mm": self.mm} if self.mode == "mm" else {})}


@dataclass
class SfmReport:
    out: Path
    frames: list[int]             # source frames written, in order
    unregistered: dict[int, str]
    similarity: dict              # what was applied to the SfM model: scale, rotation, translation
    stats: dict


def check_request(seq: fmt.Sequence, settings: sfm.SfmSettings, scale: Scale, dense: bool = False) -> None:
    """Refuse, before any work, what cannot be done."""
    sfm.check_input(seq)
    if dense and ("camera" in seq.meta or seq.depth_kind != fmt.DEPTH_KIND_Z):
        raise EndosimError(f"{seq.path}: --depth dense sweeps planes through a pinhole camera; this sequence has "
                           "a lens model (meta.json \"camera\"): use --depth sparse")
    if settings.refine_intrinsics and "camera" in seq.meta:
        raise EndosimError(f"{seq.path}: --refine-intrinsics refines a pinhole K; this sequence's lens model "
                           "(meta.json \"camera\") is held fixed, so leave the option out")
    if scale.mode == "gt" and not seq.has_poses:
        raise EndosimError(f"{seq.path}: --scale gt needs the sequence's true poses, and it has none "
                           "(use --scale-mm MM or --scale relative)")
    if scale.mode not in ("gt", "mm", "relative"):
        raise ValueError(f"scale mode {scale.mode!r}")


def fingerprint(seq: fmt.Sequence, settings: sfm.SfmSettings, scale: Scale, dense: dict | None) -> dict:
    return {"command": "sfm", "input": str(seq.path.resolve()), "settings": sfm.settings_record(settings),
            "scale": scale.record(), "dense": dense}


def similarity(model: sfm.SfmModel, seq: fmt.Sequence, scale: Scale,
               align: Aligner) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) taking SfM world points x to REF's world: s R x + t."""
    centres = model.poses[:, :3, 3]
    if scale.mode == "gt":
        s, R, t = align(centres, seq.poses[model.frames, :3, 3])
        return float(s), np.asarray(R), np.asarray(t)
    first = np.linalg.inv(model.poses[0])               # world = the first registered camera
    s = 1.0
    if scale.mode == "mm":
        span = float(np.linalg.norm(centres[-1] - centres[0]))
        if span <= 0:
            raise EndosimError("--scale-mm: the first and last registered cameras coincide, "
                               "so no length fixes the scale")
        s = scale.mm / span
    return s, first[:3, :3], s * first[:3, 3]


def transform_poses(poses: np.ndarray, s: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Camera-to-world poses under x -> s R x + t (rotation turned, centre moved and scaled)."""
    out = np.repeat(np.eye(4)[None], len(poses), axis=0)
    out[:, :3, :3] = R @ poses[:, :3, :3]
    out[:, :3, 3] = s * poses[:, :3, 3] @ R.T + t
    return out


def sparse_depth(model: sfm.SfmModel, k: int, width: int, height: int, s: float, kind: str) -> np.ndarray:
    """(H, W) float32 depth of frame k of the model at its observed points (scaled by s), 0 elsewhere;
    where two observations round to one pixel the nearer one is kept."""
    depth = np.zeros((height, width), np.float32)
    obs = model.observations[k]
    if not len(obs):
        return depth
    P = model.poses[k]
    X = (model.points[obs[:, 2].astype(int)] - P[:3, 3]) @ P[:3, :3]      # camera frame
    d = s * (X[:, 2] if kind == fmt.DEPTH_KIND_Z else np.linalg.norm(X, axis=1))
    u, v = np.rint(obs[:, 0]).astype(int), np.rint(obs[:, 1]).astype(int)
    keep = (X[:, 2] > 0) & (d > 0) & (d <= MAX_DEPTH_MM) & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    order = np.argsort(-d[keep])                      # far first, so the nearest is written last
    depth[v[keep][order], u[keep][order]] = d[keep][order]
    return depth


def mesh_depths(vertices: np.ndarray, faces: np.ndarray, K: np.ndarray, width: int, height: int,
                poses: np.ndarray, progress: bool) -> list[np.ndarray]:
    """z-depth of the mesh through each pixel centre at each pose (the renderer's ray cast, as
    `endosim reference` renders a COLMAP model's mesh), 0 where no triangle is hit."""
    from sim.render import Renderer
    renderer = Renderer.depth_only(vertices, faces, K, width, height, two_sided=True)
    out = []
    with progress_bar(len(poses), progress, "sfm: depth from the mesh", "frame") as bar:
        for a in range(0, len(poses), DEPTH_BATCH):
            out.extend(np.asarray(d, np.float32) for d in renderer.depths(poses[a:a + DEPTH_BATCH]))
            bar.update(min(DEPTH_BATCH, len(poses) - a))
    return out


def build_reference(seq_path, out, settings: sfm.SfmSettings, scale: Scale, align: Aligner,
                    overwrite: bool = False, progress: bool = True, densify: Densifier | None = None,
                    dense_record: dict | None = None) -> SfmReport:
    """Write REF (module docstring). With ``densify`` its depth is rendered from the mesh that
    densify fuses from multi-view stereo (``dense_record``: its settings, for the fingerprint)."""
    seq = fmt.read_sequence(seq_path)
    check_request(seq, settings, scale, dense=densify is not None)
    dense_fp = dense_record if densify is not None else None
    with SequenceWriter(out, fingerprint(seq, settings, scale, dense_fp), overwrite=overwrite) as writer:
        with tempfile.TemporaryDirectory(prefix="endosim-sfm-") as work:
            model = sfm.reconstruct(seq, Path(work), settings, progress=progress)
        s, R, t = similarity(model, seq, scale, align)
        poses = transform_poses(model.poses, s, R, t)
        kind = seq.depth_kind                   # as the input's: z, or range along the ray (a fisheye)
        depths = [sparse_depth(model, k, seq.width, seq.height, s, kind) for k in range(len(model.frames))]
        dense_info = None
        if densify is not None:
            with progress_bar(len(poses), progress, "sfm: multi-view stereo", "frame") as bar:
                vertices, faces, dense_info = densify([seq.rgb(i) for i in model.frames], poses, model.K, depths,
                                                      progress=bar.update)
            depths = mesh_depths(vertices, faces, model.K, seq.width, seq.height, poses, progress)
            writer.write_mesh(vertices, faces)
        with progress_bar(len(model.frames), progress, "sfm: writing the reference", "frame") as bar:
            for k, i in enumerate(model.frames):
                writer.write_frame(k, seq.rgb(i), depths[k])
                bar.update(1)
        writer.write_poses(seq.timestamps[model.frames], poses)
        sim = {"scale": s, "rotation": R.tolist(), "translation": t.tolist(), **scale.record(),
               "meaning": "SfM world x -> s R x + t"}
        writer.finish(reference_meta(seq, model, settings, sim, kind, dense_info))
    return SfmReport(Path(out), model.frames, model.unregistered, sim, model.stats)


def reference_meta(seq: fmt.Sequence, model: sfm.SfmModel, settings: sfm.SfmSettings, sim: dict, kind: str,
                   dense: dict | None = None) -> dict:
    extra = {}
    if "camera" in seq.meta:                    # the input's lens model (COLMAP held it fixed)
        extra["camera"] = seq.meta["camera"]
    if kind != fmt.DEPTH_KIND_Z:
        extra["depth_kind"] = kind
    for key in (fmt.MASK_KEY, "tone"):
        if key in seq.meta:
            extra[key] = seq.meta[key]
    exposures = fmt.frame_exposures(seq.meta)
    if exposures is not None:
        extra[fmt.EXPOSURES_KEY] = exposures[model.frames].tolist()
    source = {
        "generator": GENERATOR,
        "input": str(seq.path.resolve()),
        "frames": model.frames,                     # REF frame k is input frame frames[k]
        "unregistered": {str(i): why for i, why in sorted(model.unregistered.items())},
        "stages": {
            "features": {"method": "SIFT (COLMAP)", "max_features": settings.max_features,
                         "peak_threshold": settings.peak_threshold,
                         "lens_mask_margin_px": None if seq.image_mask is None else sfm.MASK_MARGIN_PX},
            "matching": {"method": "sequential", "overlap": settings.overlap},
            "mapping": {"mapper": settings.mapper, "init_min_tri_angle_deg": settings.init_min_tri_angle_deg,
                        "refine_intrinsics": settings.refine_intrinsics, "seed": settings.seed,
                        "threads": settings.threads},
            "depth": ({"method": "sparse: the depth of each observed triangulated point at its rounded pixel, "
                                 "0 elsewhere; no dense stereo", "depth_kind": kind} if dense is None else
                      {"method": "dense: plane-sweep stereo, fused by TSDF into mesh.ply, depth ray cast from "
                                 "the mesh at the SfM poses", "depth_kind": kind, "mvs": dense}),
            "scale": sim,
        },
        "model": {**{k: v for k, v in model.stats.items()}, "K": model.K.tolist(), "lens": model.lens.to_dict()},
        "versions": {"endosim": endosim.__version__},
    }
    unit = fmt.DEPTH_UNIT_RELATIVE if sim["mode"] == "relative" else fmt.DEPTH_UNIT_MM
    return fmt.make_meta(frames=len(model.frames), width=seq.width, height=seq.height, K=model.K, fps=seq.fps,
                         light=seq.meta["light"], source=source, depth_unit=unit, **extra)
