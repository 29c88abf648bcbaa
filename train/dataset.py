"""The public way to train anything on endosim sequences: a torch Dataset of frame triplets.

``TripletDataset`` (train/data.py) is what endosim's own trainer uses, so it is exposed as it
is, with one addition: ``ground_truth=("normals", "flow", "occlusion")`` adds the optional
channels of the target frame (docs/channels.md). Each item is a dict of tensors, and
``torch.utils.data.DataLoader`` batches it with its default collate:

    target, prev, next   (C, H, W) float32 in [0, 1]: frames t, t - stride, t + stride, with C
                         from ``channels``: "red" (the paper's input), "gray" or "rgb"
    K                    (3, 3) intrinsics at ``size`` (pixel centre of (u, v) at (u, v))
    depth                (1, H, W) z-depth of the target in units of ``depth_scale`` mm, 0 = none
    T_prev_t, T_next_t   (4, 4) maps target-frame points into each source frame (translation
                         in depth_scale units): the relative poses at the stride
    sequence, frame      ints, to find the triplet again
    light_cutoff, light_beam_width    with light=True: the spotlight's angles (radians)
    tone_knee, tone_gamma, exposure_ratio_prev, exposure_ratio_next, mask
                         when a sequence declares its camera response (the tone curve, e_t / e_s
                         of meta.json "exposures", the lens mask)
    aug_target, aug_prev, aug_next    with augment=True: what a network should see
    normals              (3, H, W) unit normals, OpenCV camera frame     (ground_truth)
    flow                 (2, H, W) pixels, to frame t + 1 (not t + stride) (ground_truth)
    occlusion            (1, H, W) uint8 codes of that flow, 0 valid      (ground_truth)

``depth_scale=1`` keeps millimetres (the default is the median depth, endosim's training unit).
The optional channels are given at the sequences' own size: with ``ground_truth``, ``size`` must
be it. Torch is imported here, never by endosim/ (``endosim.format.read_sequence`` is the
torch-free way in). docs/export.md has a runnable monodepth2-style loop.
"""

from __future__ import annotations

from pathlib import Path

import torch

from endosim import EndosimError, format as fmt
from train.data import CHANNELS, TripletDataset as _Triplets

GROUND_TRUTH = fmt.CHANNELS          # normals, flow, occlusion
__all__ = ["CHANNELS", "GROUND_TRUTH", "TripletDataset"]


class TripletDataset(_Triplets):
    """train.data.TripletDataset plus ``ground_truth`` channels; the module docstring lists every key."""

    def __init__(self, paths: list[str | Path], size: tuple[int, int] | None = None, channels: str = "red",
                 depth_scale: float | None = None, augment: bool = False, seed: int = 0, stride: int = 1,
                 light: bool = False, ground_truth: tuple[str, ...] = ()):
        super().__init__(paths, size=size, channels=channels, depth_scale=depth_scale, augment=augment,
                         seed=seed, stride=stride, light=light)
        unknown = sorted(set(ground_truth) - set(GROUND_TRUTH))
        if unknown:
            raise EndosimError(f"ground_truth: {', '.join(unknown)} is not one of {', '.join(GROUND_TRUTH)}")
        for p, seq in zip(self.paths, self.sequences):
            missing = [c for c in ground_truth if not seq.has_channel(c)]
            if missing:
                raise EndosimError(f"{p}: has no {', '.join(missing)} channel (render it with --channels)")
            if ground_truth and (seq.width, seq.height) != tuple(self.size):
                raise EndosimError(f"{p}: ground_truth channels are given at the sequence's size "
                                   f"{seq.width}x{seq.height}; leave size out or pass that size")
        self.ground_truth = tuple(ground_truth)

    def __getitem__(self, index: int) -> dict:
        item = super().__getitem__(index)
        seq = self.sequences[item["sequence"]]
        t = item["frame"]
        if "normals" in self.ground_truth:
            item["normals"] = torch.from_numpy(seq.normals(t)).permute(2, 0, 1).float()
        if "flow" in self.ground_truth:
            item["flow"] = torch.from_numpy(seq.flow(t)).permute(2, 0, 1).float()
        if "occlusion" in self.ground_truth:
            item["occlusion"] = torch.from_numpy(seq.occlusion(t))[None]
        return item
