"""`endosim perturb SEQ --out REF`: a copy of a sequence whose references (depth maps and
poses.txt) carry errors of a known kind and size, drawn from a seed; the frames are the
source's own files, hard-linked (copied across file systems). docs/perturb.md.

Conventions (endosim.format): poses camera-to-world, mm; T_s_t = inv(P_s) @ P_t.

Poses, in this order:
1. scale: every camera centre times ``scale`` (about the world origin), and every depth map
   too, so the reference is the true world magnified: a similarity, which no warp and no
   check can see (SfM's unknown scale); the noise and drift below are in its mm.
2. drift: every frame-to-frame step P_{i-1}^-1 P_i gains the same error, right-multiplied in
   the camera frame of the step's first frame: a rotation of drift_deg / 100 degrees about a
   drawn axis and a translation of drift_mm / 100 mm along a drawn direction. The error of a
   frame 100 steps on is then drift_deg and drift_mm (exactly, for a camera that does not
   turn; about, otherwise, as the steps' errors are turned by the motion between them).
3. per-frame noise: P_i @ [exp(w_i) | t_i], in frame i's camera frame (a rotation about the
   camera's own centre and axes, a translation along its axes), w_i and t_i isotropic normal
   vectors whose RMS length is rot_noise_deg and trans_noise_mm (each axis sigma / sqrt 3):
   rotation noise leaves the camera centres where they were.

Depth (valid pixels only: 0 stays 0), in this order: scale; blur, a Gaussian of depth_blur_mm on
the surface, depth_blur_mm * fx / (the frame's median depth) pixels, over the valid pixels alone
(normalised convolution: no depth leaks from the no-surface pixels); bias, depth_bias_mm added;
noise, times exp(depth_noise * z), z standard normal per pixel (depth_noise is the standard deviation of
the log error, ~ the relative error when small); holes, round(holes * valid pixels) of each
frame's valid pixels, drawn without replacement, set to 0.

Every draw comes from its own stream of ``seed`` (one for the pose noise, one for the drift's
axis and direction, one per frame for the depth noise and for the holes), so a perturbation
of one kind does not change when another is added. meta.json ``source`` records the options,
the seed and what was drawn (the RMS of the noise drawn, the drift's axis and direction, each
frame's blur in pixels and hole count). mesh.ply and the optional channels (normals, flow,
occlusion) belong to the truth and are left out.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.spatial.transform import Rotation

from endosim import EndosimError, ParameterError, format as fmt
from endosim.atomic import atomic_path
from endosim.progress import progress_bar
from endosim.writer import SequenceWriter

__all__ = [
    "DRIFT_FRAMES", "Perturbation", "perturb_poses", "blur_depth", "perturb_depth", "least_depth", "check_applicable",
    "perturb_sequence",
]

MODEL = "endosim perturb v1"        # the fingerprint's: a change of what the options mean changes it
DRIFT_FRAMES = 100                  # drift is given per this many frames
STREAMS = {"pose_noise": 0, "drift": 1, "depth_noise": 2, "holes": 3}


@dataclass(frozen=True)
class Perturbation:
    """Sizes of each error; the defaults change nothing. Units in the names (mm, degrees)."""
    rot_noise_deg: float = 0.0      # RMS angle of each frame's rotation error
    trans_noise_mm: float = 0.0     # RMS length of each frame's translation error
    drift_deg: float = 0.0          # rotation drift per 100 frames
    drift_mm: float = 0.0           # translation drift per 100 frames
    scale: float = 1.0              # global scale of the reference: translations and depth
    depth_noise: float = 0.0        # multiplicative depth noise, sd of log(d' / d)
    depth_bias_mm: float = 0.0      # added to every valid depth
    depth_blur_mm: float = 0.0      # Gaussian sigma on the surface
    holes: float = 0.0              # fraction of each frame's valid pixels set to 0

    def check(self) -> None:
        """A ParameterError naming the first value out of its range."""
        for name in ("rot_noise_deg", "trans_noise_mm", "drift_deg", "drift_mm", "depth_noise", "depth_blur_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ParameterError(name, f"must be a finite number >= 0, got {v}")
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ParameterError("scale", f"must be a finite number > 0, got {self.scale}")
        if not math.isfinite(self.depth_bias_mm):
            raise ParameterError("depth_bias_mm", f"must be a finite number, got {self.depth_bias_mm}")
        if not (math.isfinite(self.holes) and 0 <= self.holes < 1):
            raise ParameterError("holes", f"must be in [0, 1), got {self.holes}")
        if self.rot_noise_deg > 180 or self.drift_deg > 180 * DRIFT_FRAMES:
            raise ParameterError("rot_noise_deg" if self.rot_noise_deg > 180 else "drift_deg",
                                 "must be at most 180 degrees (per step)")

    @property
    def poses_change(self) -> bool:
        return bool(self.rot_noise_deg or self.trans_noise_mm or self.drift_deg or self.drift_mm or self.scale != 1)

    @property
    def depth_changes(self) -> bool:
        return bool(self.scale != 1 or self.depth_noise or self.depth_bias_mm or self.depth_blur_mm or self.holes)


def _rng(seed: int, stream: str, *more: int) -> np.random.Generator:
    return np.random.default_rng([seed, STREAMS[stream], *more])


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _rigid(rotvec: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(..., 4, 4) from axis-angle vectors (..., 3) in radians and translations (..., 3)."""
    rotvec = np.asarray(rotvec, float)
    out = np.zeros(rotvec.shape[:-1] + (4, 4))
    out[..., :3, :3] = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix().reshape(rotvec.shape[:-1] + (3, 3))
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def perturb_poses(poses: np.ndarray, p: Perturbation, seed: int) -> tuple[np.ndarray, dict]:
    """(perturbed (N, 4, 4) camera-to-world poses, what was drawn): scale, drift, then the
    per-frame noise (module docstring)."""
    P = np.array(poses, dtype=np.float64)
    P[:, :3, 3] *= p.scale
    drawn = {}
    if p.drift_deg or p.drift_mm:
        rng = _rng(seed, "drift")
        axis, direction = _unit(rng), _unit(rng)
        step = _rigid(axis * math.radians(p.drift_deg) / DRIFT_FRAMES, direction * p.drift_mm / DRIFT_FRAMES)
        out = P.copy()
        for i in range(1, len(P)):
            out[i] = out[i - 1] @ np.linalg.inv(P[i - 1]) @ P[i] @ step
        P = out
        drawn.update(drift_axis=axis.tolist(), drift_direction=direction.tolist())
    if p.rot_noise_deg or p.trans_noise_mm:
        rng = _rng(seed, "pose_noise")
        w = rng.normal(size=(len(P), 3)) * math.radians(p.rot_noise_deg) / math.sqrt(3)
        t = rng.normal(size=(len(P), 3)) * p.trans_noise_mm / math.sqrt(3)
        P = P @ _rigid(w, t)
        drawn.update(rot_noise_rms_deg=math.degrees(float(np.sqrt((w ** 2).sum(1).mean()))),
                     trans_noise_rms_mm=float(np.sqrt((t ** 2).sum(1).mean())))
    return P, drawn


def blur_depth(depth: np.ndarray, sigma_px: float) -> np.ndarray:
    """A Gaussian blur of sigma_px over the valid (> 0) pixels only (normalised convolution);
    the invalid pixels stay 0."""
    valid = depth > 0
    if sigma_px <= 0 or not valid.any():
        return depth.copy()
    m = valid.astype(np.float64)
    num = ndimage.gaussian_filter(np.where(valid, depth, 0.0).astype(np.float64), sigma_px, mode="constant")
    den = ndimage.gaussian_filter(m, sigma_px, mode="constant")
    out = np.zeros_like(depth)
    out[valid] = (num[valid] / np.maximum(den[valid], 1e-12)).astype(depth.dtype)
    return out


def perturb_depth(depth: np.ndarray, i: int, fx: float, p: Perturbation, seed: int) -> tuple[np.ndarray, dict]:
    """(frame i's perturbed depth (H, W) float32, what was drawn for it): scale, blur, bias,
    noise, holes (module docstring)."""
    valid = depth > 0
    d = np.where(valid, depth.astype(np.float64) * p.scale, 0.0)
    drawn = {}
    if p.depth_blur_mm and valid.any():
        sigma_px = p.depth_blur_mm * fx / float(np.median(d[valid]))
        d = blur_depth(d, sigma_px)
        drawn["blur_px"] = sigma_px
    d[valid] += p.depth_bias_mm
    if p.depth_noise:
        d[valid] *= np.exp(p.depth_noise * _rng(seed, "depth_noise", i).normal(size=int(valid.sum())))
    if (d[valid] <= 0).any():      # check_applicable refuses such a bias up front
        raise ParameterError("depth_bias_mm", f"{p.depth_bias_mm:g} makes depth <= 0 in frame {i}")
    if p.holes:
        idx = np.flatnonzero(valid)
        k = int(round(p.holes * idx.size))
        d.flat[_rng(seed, "holes", i).choice(idx, size=k, replace=False)] = 0.0
        drawn["holes"] = k
    return d.astype(np.float32), drawn


def _link_frame(src: Path, dst: Path) -> None:
    """dst is src's file (a hard link), else a copy: the frames are never re-encoded (nor an
    unchanged reference rewritten)."""
    with atomic_path(dst, durable=False) as tmp:
        try:
            os.link(src, tmp)
        except OSError:
            shutil.copyfile(src, tmp)


def least_depth(seq: fmt.Sequence) -> float:
    """The least valid depth over the sequence's frames (inf without any)."""
    least = math.inf
    for i in range(len(seq)):
        d = seq.depth(i)
        if (d > 0).any():
            least = min(least, float(d[d > 0].min()))
    return least


def check_applicable(seq: fmt.Sequence, p: Perturbation) -> None:
    """One-line refusals before any work: a reference the sequence does not have, mm errors on
    relative depth, a bias that would make depth <= 0."""
    if p.poses_change and not seq.has_poses:
        raise EndosimError(f"{seq.path}: has no poses (meta.json \"poses\": \"none\"); nothing to perturb there")
    if p.depth_changes and not seq.has_depth:
        raise EndosimError(f"{seq.path}: has no depth (meta.json \"depth\": \"none\"); nothing to perturb there")
    if (p.depth_bias_mm or p.depth_blur_mm) and seq.depth_unit != fmt.DEPTH_UNIT_MM:
        raise EndosimError(f"{seq.path}: depth is '{seq.depth_unit}', not mm: a bias or blur in mm means nothing")
    if p.depth_bias_mm < 0 and seq.has_depth and -p.depth_bias_mm >= least_depth(seq) * p.scale:
        raise ParameterError("depth_bias_mm", f"{p.depth_bias_mm:g} makes depth <= 0 (the least depth of "
                             f"{seq.path} is {least_depth(seq) * p.scale:.3f} mm after the scale)")


def perturb_sequence(src: str | Path, out: str | Path, p: Perturbation, seed: int = 0, overwrite: bool = False,
                     progress: bool = True) -> Path:
    """Write out/, the sequence at src with its references perturbed by p (module docstring)."""
    p.check()
    src, out = Path(src), Path(out)
    seq = fmt.read_sequence(src)
    check_applicable(seq, p)
    options = dataclasses.asdict(p)
    fingerprint = {"perturb": MODEL, "source": str(src.resolve()), "seed": int(seed), **options}
    with SequenceWriter(out, fingerprint, overwrite=overwrite) as w:
        poses, drawn = perturb_poses(seq.poses, p, seed) if p.poses_change else (seq.poses, {})
        blur, holes = [], []
        bar = progress_bar(len(seq), progress, f"perturb {src.name}", "frame")
        try:
            for i in range(len(seq)):
                if seq.has_depth and not p.depth_changes:     # the source's file, as for the frames
                    _link_frame(fmt.depth_path(src, i), fmt.depth_path(out, i))
                elif seq.has_depth:
                    depth, frame = perturb_depth(seq.depth(i), i, float(seq.K[0, 0]), p, seed)
                    fmt.write_depth(out, i, depth)
                    blur += [frame["blur_px"]] if "blur_px" in frame else []
                    holes += [frame["holes"]] if "holes" in frame else []
                _link_frame(fmt.rgb_path(src, i), fmt.rgb_path(out, i))
                bar.update(1)
        finally:
            bar.close()
        if p.poses_change:
            w.write_poses(seq.timestamps, poses)
        elif seq.has_poses:      # byte for byte: a rewrite would round the quaternions again
            _link_frame(src / fmt.POSES_FILE, out / fmt.POSES_FILE)
        drawn.update({k: v for k, v in (("blur_px", blur), ("holes", holes)) if v})
        meta = {k: v for k, v in seq.meta.items() if k not in ("channels", "surfaces")}
        meta["source"] = {"perturbed_by": "real.perturb.perturb_sequence", "model": MODEL,
                          "source_folder": str(src.resolve()), "seed": int(seed), "perturbation": options,
                          "pose_noise_frame": "camera (right-multiplied: P_i @ E_i)", "drawn": drawn,
                          "left_out": [fmt.MESH_FILE] * seq.has_mesh + list(seq.channels),
                          "of": seq.meta.get("source")}
        w.finish(meta)
    return out
