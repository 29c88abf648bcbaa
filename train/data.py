"""Triplets (t-1, t, t+1) from sequence folders, for training and checking the losses.

Units: everything geometric leaves here in one normalised unit, `depth_scale` millimetres
(default: the median valid depth of the given sequences), so that the paper's loss weights and
the network's depth range mean the same on every dataset. Multiply depths and translations by
`depth_scale` to get millimetres back.

Resizing keeps the pixel-centre convention (docs/design.md): pixel u' of the resized image covers old
coordinates around u = (u' + 0.5) / s - 0.5, so fx' = s fx and cx' = s (cx + 0.5) - 0.5.
Images are area-averaged (antialiased bilinear); depth is interpolated bilinearly at the new
pixel centres and is 0 wherever one of the four source pixels is invalid or the four differ by
more than 5% (a depth edge, where interpolation would invent a surface).

Augmentation is photometric only (brightness, contrast, gamma), drawn once per triplet and
applied to all three frames alike. It changes only what the networks see (aug_prev, aug_target,
aug_next); the losses compare the clean frames under prev, target, next, as monodepth2 does, so
the loss at the ground truth does not depend on the augmentation, and the light model
(train.lighting) gets the camera's own values. Geometric augmentation is left out: a flip is
not a rigid motion and would break the poses, and crops would have to move K.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from endosim import EndosimError, format as fmt, lens as lenses
from endosim.lens import resize_intrinsics
from endosim.rotations import relative_pose
from endosim.validate import validate
from train.lighting import SpotLight
from train.methods import BY_NAME
from train.options import CHANNELS

__all__ = [
    "resize_intrinsics", "CHANNELS", "select_channels", "resize_depth", "load_image", "load_depth", "median_depth",
    "NEEDS_GROUND_TRUTH", "require_references", "require_ground_truth", "sequence_folders", "lens_tables",
    "resize_mask", "camera_responses", "TripletDataset",
]

# TripletDataset keeps the frames and depth maps it has decoded and resized, up to this many
# bytes: each frame is read once per run instead of once per triplet it is in (a medium subject
# at 160 x 128 is 600 x 160 KB with its depth; the paper's 4 x 2000 frames at 288 x 256, 4.7 GB).
CACHE_BYTES = 2 * 2 ** 30


def select_channels(rgb: torch.Tensor, channels: str) -> torch.Tensor:
    """(3, H, W) in [0, 1] -> (C, H, W): red (the paper's input), Rec. 601 gray, or rgb."""
    if channels == "red":
        return rgb[:1]
    if channels == "gray":
        return (0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2])[None]
    if channels == "rgb":
        return rgb
    raise EndosimError(f"channels must be one of {', '.join(CHANNELS)}, got '{channels}'")


def resize_depth(depth: torch.Tensor, new_size: tuple[int, int]) -> torch.Tensor:
    """(1, H, W) z-depth -> (1, H', W') sampled at the new pixel centres (0 = invalid)."""
    h, w = depth.shape[-2:]
    W2, H2 = new_size
    # old coordinates of the new pixel centres, normalised for align_corners=True
    u = (torch.arange(W2, dtype=torch.float64) + 0.5) * (w / W2) - 0.5
    v = (torch.arange(H2, dtype=torch.float64) + 0.5) * (h / H2) - 0.5
    u0 = u.floor().clamp(0, w - 2).long()
    v0 = v.floor().clamp(0, h - 2).long()
    fu = (u - u0).clamp(0, 1)[None, :]
    fv = (v - v0).clamp(0, 1)[:, None]
    d = depth[0].double()
    a, b = d[v0][:, u0], d[v0][:, u0 + 1]
    c, e = d[v0 + 1][:, u0], d[v0 + 1][:, u0 + 1]
    out = (a * (1 - fu) + b * fu) * (1 - fv) + (c * (1 - fu) + e * fu) * fv
    corners = torch.stack([a, b, c, e])
    lo, hi = corners.min(0).values, corners.max(0).values
    ok = (lo > 0) & (hi <= 1.05 * lo)
    return torch.where(ok, out, torch.zeros_like(out)).float()[None]


def load_image(seq, i: int, channels: str, size: tuple[int, int]) -> torch.Tensor:
    """Frame i of a Sequence as (C, H', W') float32 in [0, 1] at size (W', H')."""
    rgb = torch.from_numpy(np.array(seq.rgb(i))).permute(2, 0, 1).float() / 255.0
    img = select_channels(rgb, channels)
    if (seq.width, seq.height) != tuple(size):
        img = F.interpolate(img[None], size=(size[1], size[0]), mode="bilinear",
                            align_corners=False, antialias=True)[0]
    return img


def load_depth(seq, i: int, size: tuple[int, int]) -> torch.Tensor:
    """Depth of frame i as (1, H', W') float32 mm at size (W', H') (0 = invalid)."""
    depth = torch.from_numpy(seq.depth(i))[None]
    return depth if (seq.width, seq.height) == tuple(size) else resize_depth(depth, size)


def median_depth(paths: list[Path], frames_per_sequence: int = 5) -> float:
    """Median valid depth (mm) over a few evenly spaced frames of each sequence with depth maps;
    1.0 when none has any (frames without ground truth: self-supervised depth is up to scale)."""
    values = []
    with_depth = [p for p in paths if fmt.read_sequence(p).has_depth]
    if paths and not with_depth:
        return 1.0
    for p in with_depth:
        seq = fmt.read_sequence(p)
        for i in np.unique(np.linspace(0, len(seq) - 1, min(len(seq), frames_per_sequence)).astype(int)):
            d = seq.depth(int(i))
            values.append(d[d > 0])
    values = np.concatenate(values) if values else np.zeros(0)
    if values.size == 0:
        raise EndosimError(f"no valid depth in {', '.join(map(str, paths))}")
    return float(np.median(values))


# Methods whose loss uses the reference depth and poses (train.methods says which).
NEEDS_GROUND_TRUTH = tuple(m.name for m in BY_NAME.values() if m.needs_ground_truth)


def require_references(paths: list[str | Path], needs: tuple[str, ...], purpose: str,
                       pose_frames: int = 1) -> None:
    """Refuse, in one line naming the sequence, any sequence whose meta.json declares none of
    the references in `needs` ("depth", "poses"; endosim import frames writes such sequences):
    before any work starts, so nothing is scored against placeholder zeros or identities.
    ``pose_frames``: where poses are scored, the frames a sequence needs for that (2: one frame
    has no motion, and aligning one pose to another is exact, so its errors would be 0)."""
    for p in sequence_folders(paths):
        seq = fmt.read_sequence(p)
        has = {"depth": seq.has_depth, "poses": seq.has_poses}
        missing = [what for what in needs if not has[what]]
        if missing:
            raise EndosimError(f"{p}: has no ground-truth {' or '.join(missing)} (meta.json declares none); "
                               f"{purpose}")
        if "poses" in needs and len(seq) < pose_frames:
            raise EndosimError(f"{p}: has {len(seq)} frame(s); pose errors need at least {pose_frames} "
                               "(there is no motion to align or score)")


def require_ground_truth(method: str, paths: list[str | Path]) -> None:
    """Refuse training a method that needs ground truth on a sequence without depth or poses."""
    if method in NEEDS_GROUND_TRUTH:
        free = [m.name for m in BY_NAME.values() if not m.needs_ground_truth]
        require_references(paths, ("depth", "poses"),
                           f"method {method} needs both, method {' or '.join(free)} needs neither")


def sequence_folders(paths: list[str | Path]) -> list[Path]:
    """Sequence folders from a mix of sequence and dataset folders (validated shallowly)."""
    out = []
    for p in map(Path, paths):
        summary = validate(p, deep=False)
        out += [p] if summary["kind"] == "sequence" else [p / name for name in summary["sequences"]]
    return out


def lens_tables(paths: list[Path], sequences: list, size: tuple[int, int]) -> list[dict] | None:
    """Per sequence, the wide-angle lens of its meta.json "camera" as the tensors of
    train.geometry.LensCamera (keys geometry.LENS_KEYS) at the training size; None when every
    sequence is a pinhole. Pinhole and lens sequences cannot share batches: refused."""
    lenses_ = [seq.lens for seq in sequences]
    wide = [not lens.is_pinhole for lens in lenses_]
    if not any(wide):
        return None
    if not all(wide):
        raise EndosimError(f"{paths[wide.index(False)]} is a pinhole sequence and {paths[wide.index(True)]} is not: "
                           "train on sequences of one kind of camera (docs/optics.md)")
    out = []
    for p, seq, lens in zip(paths, sequences, lenses_):
        if seq.has_depth and seq.depth_kind != fmt.DEPTH_KIND_RANGE:
            raise EndosimError(f"{p}: camera model {lens.model} needs depth_kind 'range', got {seq.depth_kind!r}")
        try:
            cam = lenses.radial_camera(seq.K, lens, (seq.width, seq.height), size)
        except lenses.LensError as e:
            raise EndosimError(f"{p}: {e}") from None
        rays = np.nan_to_num(cam["rays"], nan=0.0)      # a pixel without a ray: depth 0 there anyway
        out.append({"lens_rays": torch.from_numpy(rays).permute(2, 0, 1).float(),
                    "lens_radial": torch.from_numpy(cam["radial"]).float(),
                    "lens_theta_max": torch.tensor(cam["theta_max"], dtype=torch.float32),
                    "lens_affine": torch.from_numpy(cam["affine"]).float()})
    return out


def resize_mask(mask: np.ndarray, size: tuple[int, int]) -> torch.Tensor:
    """(H, W) bool lens mask -> (1, H', W') float32 at size (W', H'): 1 where the area-averaged
    pixel lies wholly inside (an image pixel there mixes no black border), else 0."""
    m = torch.from_numpy(mask.astype(np.float32))[None]
    if tuple(size) != (mask.shape[1], mask.shape[0]):
        m = F.interpolate(m[None], size=(size[1], size[0]), mode="bilinear", align_corners=False,
                          antialias=True)[0]
    return (m >= 1 - 1e-4).float()


def camera_responses(sequences: list, size: tuple[int, int]) -> list[dict] | None:
    """Per sequence, what TripletDataset hands out of its camera response (tone curve,
    per-frame exposures, lens mask), with neutral values where one sequence declares what
    another does not (so every item of a batch has the same keys); None when none declares any."""
    tones = [fmt.tone_params(s.meta) if fmt.TONE_KEY in s.meta else None for s in sequences]
    exposures = [fmt.frame_exposures(s.meta) for s in sequences]
    masks = [s.image_mask for s in sequences]
    if all(v is None for v in tones + exposures + masks):
        return None
    out = []
    for s, tone, e, m in zip(sequences, tones, exposures, masks):
        r = {}
        if any(v is not None for v in tones):
            knee, gamma = tone or (1.0, 1.0)
            r.update(tone_knee=torch.tensor(knee, dtype=torch.float32),
                     tone_gamma=torch.tensor(gamma, dtype=torch.float32))
        if any(v is not None for v in exposures):
            r["exposures"] = e if e is not None else np.ones(len(s))
        if any(v is not None for v in masks):
            r["mask"] = resize_mask(m if m is not None else np.ones((s.height, s.width), bool), size)
        out.append(r)
    return out


class TripletDataset(torch.utils.data.Dataset):
    """Every (t-k, t, t+k) of the given sequences (k = stride, default 1) as a dict of tensors:

    target, prev, next (C, H, W) float32 in [0, 1], the frames as stored (never augmented);
    with augment on also aug_target, aug_prev, aug_next, the augmented frames the networks see;
    K (3, 3); depth (1, H, W) of the target in units of depth_scale mm (0 = invalid);
    T_prev_t, T_next_t (4, 4) reference transforms that map target-frame points into each
    source frame (translation in depth_scale units); sequence, frame (ints) to find the triplet
    again. With light=True also light_cutoff, light_beam_width (float32 scalars, radians): the
    spotlight of the item's sequence from its meta.json "light" (train.lighting.SpotLight);
    every sequence must then be spotlit. The camera's response, when any sequence declares it
    (docs/design.md, "meta.json"; a sequence without gets the neutral value): tone_knee, tone_gamma
    (float32 scalars; 1, 1: plain sRGB) of meta.json "tone"; exposure_ratio_prev,
    exposure_ratio_next (float32 scalars, e_t / e_s of meta.json "exposures"; 1 without); mask
    (1, H, W) float32, 1 inside the lens mask (meta.json "mask"; at another size, 1 where the
    resized pixel lies wholly inside) and 0 outside, where the depth is 0 too.

    Decoded and resized frames and depth maps are kept in memory up to ``cache_bytes``
    (CACHE_BYTES), so each is read once per run.
    """

    def __init__(self, paths: list[str | Path], size: tuple[int, int] | None = None,
                 channels: str = "red", depth_scale: float | None = None, augment: bool = False,
                 seed: int = 0, stride: int = 1, light: bool = False, cache_bytes: int = CACHE_BYTES):
        select_channels(torch.zeros(3, 1, 1), channels)            # validates the name
        self._cache: dict[tuple, torch.Tensor] = {}
        self._cache_room = cache_bytes
        self.paths = sequence_folders(paths)
        self.sequences = [fmt.read_sequence(p) for p in self.paths]
        sizes = {(s.width, s.height) for s in self.sequences}
        if size is None and len(sizes) > 1:
            raise EndosimError(f"sequences have different sizes {sorted(sizes)}: pass size=(W, H)")
        self.size = size or sizes.pop()
        self.channels, self.augment, self.seed = channels, augment, seed
        self.depth_scale = float(depth_scale or median_depth(self.paths))
        self.set_stride(stride)
        self._epoch = 0
        self.lenses = lens_tables(self.paths, self.sequences, self.size)
        # one kind of camera (lens_tables refuses a mix): recorded in checkpoints for eval
        self.camera_model = self.sequences[0].lens.model
        self.responses = camera_responses(self.sequences, self.size)
        self.lights = None
        if light:
            self.lights = []
            for p, seq in zip(self.paths, self.sequences):
                try:
                    self.lights.append(SpotLight.from_meta(seq.meta.get("light"), allow_flat=False))
                except EndosimError as e:
                    raise EndosimError(f"{p}: cannot use the known light: {e}") from None

    def set_stride(self, stride: int) -> None:
        """Sources at t - stride and t + stride from now on (a stride curriculum changes it
        between epochs); the triplets are every t with both sources in its sequence."""
        if stride < 1:
            raise EndosimError(f"stride must be at least 1, got {stride}")
        items = [(k, t) for k, s in enumerate(self.sequences) for t in range(stride, len(s) - stride)]
        if not items:
            raise EndosimError(f"no triplets at stride {stride}: every sequence needs at least "
                               f"{2 * stride + 1} frames ({', '.join(map(str, self.paths))})")
        self.stride, self.items = stride, items

    def set_epoch(self, epoch: int) -> None:
        """Reseed the augmentation per epoch (call from the training loop)."""
        self._epoch = epoch

    def __len__(self) -> int:
        return len(self.items)

    def _kept(self, key: tuple, load) -> torch.Tensor:
        """load() once while the cache has room (see CACHE_BYTES); callers never modify it."""
        if key in self._cache:
            return self._cache[key]
        value = load()
        if value.nbytes <= self._cache_room:
            self._cache[key] = value
            self._cache_room -= value.nbytes
        return value

    def image(self, k: int, i: int) -> torch.Tensor:
        """Frame i of sequence k as the networks get it (load_image at the dataset's size)."""
        return self._kept(("image", k, i), lambda: load_image(self.sequences[k], i, self.channels, self.size))

    def depth(self, k: int, i: int) -> torch.Tensor:
        """Depth of frame i of sequence k in mm at the dataset's size (load_depth)."""
        return self._kept(("depth", k, i), lambda: load_depth(self.sequences[k], i, self.size))

    def __getitem__(self, index: int) -> dict:
        k, t = self.items[index]
        seq = self.sequences[k]
        frames = [self.image(k, i) for i in (t - self.stride, t, t + self.stride)]
        item = {"prev": frames[0], "target": frames[1], "next": frames[2]}
        if self.augment:
            rng = np.random.default_rng([self.seed, self._epoch, index])
            gain, contrast, gamma = rng.uniform(0.8, 1.2), rng.uniform(0.8, 1.2), rng.uniform(0.8, 1.2)
            mean = frames[1].mean()
            aug = [(((f - mean) * contrast + mean) * gain).clamp(0, 1) ** gamma for f in frames]
            item.update(aug_prev=aug[0], aug_target=aug[1], aug_next=aug[2])
        if self.lights is not None:
            item["light_cutoff"] = torch.tensor(self.lights[k].cutoff, dtype=torch.float32)
            item["light_beam_width"] = torch.tensor(self.lights[k].beam_width, dtype=torch.float32)
        depth = self.depth(k, t)
        K = resize_intrinsics(seq.K, (seq.width, seq.height), self.size)
        P = seq.poses

        def relative(s: int) -> torch.Tensor:
            T = relative_pose(P[s], P[t])            # T_s_t: target points -> source frame
            T[:3, 3] /= self.depth_scale
            return torch.from_numpy(T).float()
        if self.lenses is not None:
            item.update(self.lenses[k])
        if self.responses is not None:
            r = self.responses[k]
            item.update({key: r[key] for key in ("tone_knee", "tone_gamma", "mask") if key in r})
            if "exposures" in r:
                e = r["exposures"]
                item["exposure_ratio_prev"] = torch.tensor(e[t] / e[t - self.stride], dtype=torch.float32)
                item["exposure_ratio_next"] = torch.tensor(e[t] / e[t + self.stride], dtype=torch.float32)
        if "mask" in item:   # a resized pixel that mixes in the black border has no depth either
            depth = depth * item["mask"]
        return {**item,
                "K": torch.from_numpy(K).float(), "depth": depth / self.depth_scale,
                "T_prev_t": relative(t - self.stride), "T_next_t": relative(t + self.stride),
                "sequence": k, "frame": t}
