"""Depth and pose networks: a ResNet-18 encoder, a U-Net depth decoder and a pose decoder.

The architecture follows monodepth2 (Godard et al. 2019), which the paper builds on (Sec. II-B,
III-A: ResNet-18 for both networks, red-channel input, 288 x 256 images). Written here from the
published architecture facts; nothing is imported from torchvision or monodepth2.

Shapes and conventions
- Images enter as (B, C, H, W) float tensors; H and W must be divisible by 32 (the encoder halves
  the size five times). Any batch size works; nothing here calls ``.cuda()`` -- move the modules
  with ``.to(device)``. ``channels_last`` inputs and modules work (and run about 2x faster for
  inference on the project's CPUs).
- The networks do not normalise their input. ImageNet weights (``load_pretrained``) expect inputs
  normalised with the ImageNet mean and std: feed ``normalise_input(x, channels)`` with
  ``x`` in [0, 1]. For the pose network normalise each frame before passing it in.
- ``DepthNet``/``DepthDecoder`` return a dict ``{scale: disp}`` with plain int keys, scale s
  being the output at 1 / 2**s of the input size, disp in (0, 1). ``disp_to_depth`` maps it to
  depth in the units of ``min_depth``/``max_depth`` (millimetres in this project).
- ``PoseNet`` returns ``(axis_angle, translation)``, each (B, 3): radians, and the units of depth
  (the predicted translation only has a meaning together with the depth it is trained with).
  Which transform it is (``T_a_b`` or ``T_b_a``) is decided by the loss that trains it.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from endosim import EndosimError
from train.data import select_channels
from train.geometry import pose_vec_to_mat
from train.lighting import LearnedSpotProfile

__all__ = [
    "input_normaliser", "normalise_input", "BasicBlock", "ResNet18Encoder", "load_pretrained", "DepthDecoder",
    "disp_to_depth", "PoseDecoder", "DepthNet", "PoseNet", "DepthPoseModel",
]

# ImageNet statistics of RGB images in [0, 1] (what torchvision's pretrained weights expect).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# ITU-R BT.601 luma weights, for the statistics of a gray version of ImageNet.
LUMA = (0.299, 0.587, 0.114)


# --------------------------------------------------------------------------------------------
# Input normalisation
# --------------------------------------------------------------------------------------------

def input_normaliser(channels: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and std, each (1, C, 1, 1) float32, for inputs in [0, 1] fed to ImageNet weights.

    channels: 'red' (C=1, ImageNet's red statistics: the paper's input), 'gray' (C=1) or 'rgb' (C=3).
    For 'gray' the mean is the luma-weighted mean of the three channel means, and the std the
    luma-weighted sum of the channel stds, which is the std of the luma if the three channels
    were perfectly correlated (nearly so in natural images; an approximation, stated here).
    """
    if channels == "red":
        mean, std = IMAGENET_MEAN[:1], IMAGENET_STD[:1]
    elif channels == "gray":
        mean = (sum(w * m for w, m in zip(LUMA, IMAGENET_MEAN)),)
        std = (sum(w * s for w, s in zip(LUMA, IMAGENET_STD)),)
    elif channels == "rgb":
        mean, std = IMAGENET_MEAN, IMAGENET_STD
    else:
        raise ValueError(f"channels must be 'red', 'gray' or 'rgb', got {channels!r}")
    return (torch.tensor(mean, dtype=torch.float32).view(1, -1, 1, 1),
            torch.tensor(std, dtype=torch.float32).view(1, -1, 1, 1))


def normalise_input(x: torch.Tensor, channels: str) -> torch.Tensor:
    """(x - mean) / std with ``input_normaliser(channels)``; x (B, C, H, W) in [0, 1]."""
    mean, std = input_normaliser(channels)
    if x.shape[1] != mean.shape[1]:
        raise ValueError(f"{channels!r} input has {mean.shape[1]} channel(s), got {x.shape[1]}")
    return (x - mean.to(x)) / std.to(x)


def _check_image(x: torch.Tensor, channels: int) -> None:
    """Raise ValueError unless x is (B, channels, H, W) with H and W divisible by 32."""
    if x.dim() != 4:
        raise ValueError(f"expected a (B, C, H, W) tensor, got shape {tuple(x.shape)}")
    if x.shape[1] != channels:
        raise ValueError(f"expected {channels} input channel(s), got {x.shape[1]}")
    h, w = x.shape[-2:]
    if h % 32 or w % 32:
        raise ValueError(f"image size {w} x {h} (W x H) is not divisible by 32; "
                         "crop or resize to a multiple of 32 (e.g. 288 x 256)")


# --------------------------------------------------------------------------------------------
# ResNet-18 encoder (parameter names as torchvision's resnet18, without fc)
# --------------------------------------------------------------------------------------------

class BasicBlock(nn.Module):
    """Two 3x3 convs with a residual connection; the first conv carries the stride.

    (B, in_ch, H, W) -> (B, out_ch, H / stride, W / stride).
    """

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_ch)
        # The identity needs a 1x1 projection wherever the shape changes.
        self.downsample = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(nn.Conv2d(in_ch, out_ch, 1, stride, bias=False),
                                            nn.BatchNorm2d(out_ch))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18Encoder(nn.Module):
    """ResNet-18 without its classifier, returning the features of its five stages.

    forward(x (B, in_channels, H, W)) -> [f0 (B, 64, H/2, W/2), f1 (B, 64, H/4, W/4),
    f2 (B, 128, H/8, W/8), f3 (B, 256, H/16, W/16), f4 (B, 512, H/32, W/32)], where f0 is
    relu(bn1(conv1(x))) before the max-pool and f1..f4 are the outputs of layer1..layer4.
    The state_dict names equal torchvision's resnet18 minus ``fc.*``, so its ImageNet weights
    load with ``load_pretrained``. No input normalisation happens here (see ``normalise_input``).
    """

    num_ch_enc = (64, 64, 128, 256, 512)

    def __init__(self, in_channels: int = 3):
        super().__init__()
        self.in_channels = in_channels
        self.conv1 = nn.Conv2d(in_channels, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        self.layer1 = nn.Sequential(BasicBlock(64, 64), BasicBlock(64, 64))
        self.layer2 = nn.Sequential(BasicBlock(64, 128, 2), BasicBlock(128, 128))
        self.layer3 = nn.Sequential(BasicBlock(128, 256, 2), BasicBlock(256, 256))
        self.layer4 = nn.Sequential(BasicBlock(256, 512, 2), BasicBlock(512, 512))
        # The ResNet paper's initialisation (He et al.), as torchvision uses it.
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        _check_image(x, self.in_channels)
        f0 = self.relu(self.bn1(self.conv1(x)))
        f1 = self.layer1(self.maxpool(f0))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return [f0, f1, f2, f3, f4]


def load_pretrained(encoder: ResNet18Encoder, path: str | Path, frames: int = 1) -> None:
    """Load a local torchvision-style ResNet-18 ImageNet state_dict file into ``encoder``.

    The file is read with ``torch.load(weights_only=True, map_location="cpu")``; it may hold the
    state_dict itself or a dict with a "state_dict" key. ``fc.*`` is ignored. Files saved
    before BatchNorm had ``num_batches_tracked`` may lack those counters; the encoder keeps its own.

    conv1.weight (64, 3, 7, 7) is adapted to ``encoder.in_channels`` = ``frames`` x c:
    - c = 3 (RGB): the RGB filters as they are.
    - c = 1 (red or gray input): the sum of the three RGB filters. Then a one-channel image x gives
      the same conv1 response as the RGB network given the gray image (x, x, x). The red filter
      alone would respond as if green and blue were black, which is wrong for the gray-ish,
      strongly correlated channels of endoscopy images.
    - frames > 1 (the pose network's stacked frames): the per-frame filters repeated for each
      frame and divided by ``frames``, so a stack of identical frames responds like one frame.

    Raises EndosimError naming the file when it is missing, unreadable, not a state_dict, lacks
    keys, has keys ResNet-18 does not have, or a tensor of the wrong shape; ValueError when
    ``encoder.in_channels`` is not ``frames`` x 1 or ``frames`` x 3.
    """
    path = Path(path)
    per_frame = encoder.in_channels // frames if frames >= 1 else 0
    if frames < 1 or per_frame * frames != encoder.in_channels or per_frame not in (1, 3):
        raise ValueError(f"an encoder with {encoder.in_channels} input channels is not "
                         f"{frames} frame(s) of 1 or 3 channels")
    if not path.is_file():
        raise EndosimError(f"{path}: pretrained weights file not found")
    try:
        loaded = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # pickle, zip and weights_only errors all mean: not a weights file
        first = next((line.strip() for line in str(e).splitlines() if line.strip()), type(e).__name__)
        raise EndosimError(f"{path}: cannot read it as a torch weights file ({first})") from e
    if isinstance(loaded, Mapping) and "state_dict" in loaded:
        loaded = loaded["state_dict"]
    if not (isinstance(loaded, Mapping) and loaded
            and all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in loaded.items())):
        raise EndosimError(f"{path}: not a state_dict (a mapping of names to tensors)")

    own = encoder.state_dict()
    theirs = {k: v for k, v in loaded.items() if not k.startswith("fc.")}
    missing = [k for k in own if k not in theirs and not k.endswith("num_batches_tracked")]
    if missing:
        raise EndosimError(f"{path}: not a ResNet-18 state_dict, missing {len(missing)} key(s): "
                           + ", ".join(missing[:5]) + (" ..." if len(missing) > 5 else ""))
    unexpected = [k for k in theirs if k not in own]
    if unexpected:
        raise EndosimError(f"{path}: not a ResNet-18 state_dict, unexpected key(s): "
                           + ", ".join(unexpected[:5]) + (" ..." if len(unexpected) > 5 else ""))
    for k, v in theirs.items():
        expected = (64, 3, 7, 7) if k == "conv1.weight" else tuple(own[k].shape)
        if tuple(v.shape) != expected:
            raise EndosimError(f"{path}: {k} has shape {tuple(v.shape)}, "
                               f"ResNet-18 expects {expected}")

    state = dict(own)  # keeps our num_batches_tracked where the file has none
    state.update(theirs)
    w = theirs["conv1.weight"].float()
    if per_frame == 1:
        w = w.sum(dim=1, keepdim=True)
    state["conv1.weight"] = w.repeat(1, frames, 1, 1) / frames
    encoder.load_state_dict(state, strict=True)


# --------------------------------------------------------------------------------------------
# Depth decoder
# --------------------------------------------------------------------------------------------

def _conv3x3(in_ch: int, out_ch: int) -> nn.Conv2d:
    # Reflection padding avoids the dark borders zero padding puts into the depth maps.
    return nn.Conv2d(in_ch, out_ch, 3, padding=1, padding_mode="reflect")


class DepthDecoder(nn.Module):
    """U-Net decoder with skip connections and sigmoid disparity heads (monodepth2's layout).

    For each level i = 4 .. 0: 3x3 conv + ELU, nearest x2 upsampling, concatenation with the
    encoder feature f_{i-1} (for i > 0), 3x3 conv + ELU; decoder widths (16, 32, 64, 128, 256)
    for levels 0..4. A head (3x3 conv to 1 channel + sigmoid) reads level s for each s in
    ``scales``.

    forward(features: the encoder's 5 maps for an input (B, C, H, W)) -> dict
    {s: disp (B, 1, H / 2**s, W / 2**s) in (0, 1)} for s in ``scales`` (plain int keys).
    """

    num_ch_dec = (16, 32, 64, 128, 256)

    def __init__(self, num_ch_enc=ResNet18Encoder.num_ch_enc, scales=(0, 1, 2, 3)):
        super().__init__()
        if len(num_ch_enc) != 5:
            raise ValueError(f"num_ch_enc must have 5 entries, got {num_ch_enc}")
        if not scales or any(s not in range(4) for s in scales):
            raise ValueError(f"scales must be a non-empty subset of 0..3, got {scales}")
        self.num_ch_enc = tuple(num_ch_enc)
        self.scales = tuple(sorted(set(scales)))
        dec = self.num_ch_dec
        # upconv_a[i]: before upsampling; upconv_b[i]: after concatenating the skip.
        self.upconv_a = nn.ModuleList()
        self.upconv_b = nn.ModuleList()
        for i in range(5):
            in_a = num_ch_enc[4] if i == 4 else dec[i + 1]
            in_b = dec[i] + (num_ch_enc[i - 1] if i > 0 else 0)
            self.upconv_a.append(_conv3x3(in_a, dec[i]))
            self.upconv_b.append(_conv3x3(in_b, dec[i]))
        self.disp_heads = nn.ModuleDict({str(s): _conv3x3(dec[s], 1) for s in self.scales})

    def forward(self, features: list[torch.Tensor]) -> dict[int, torch.Tensor]:
        if len(features) != 5:
            raise ValueError(f"expected the 5 encoder feature maps, got {len(features)}")
        out: dict[int, torch.Tensor] = {}
        x = features[4]
        for i in range(4, -1, -1):
            x = F.elu(self.upconv_a[i](x))
            x = F.interpolate(x, scale_factor=2, mode="nearest")
            if i > 0:
                x = torch.cat([x, features[i - 1]], dim=1)
            x = F.elu(self.upconv_b[i](x))
            if i in self.scales:
                out[i] = torch.sigmoid(self.disp_heads[str(i)](x))
        return dict(sorted(out.items()))


def disp_to_depth(disp: torch.Tensor, min_depth: float, max_depth: float):
    """Map a sigmoid output to (scaled_disp, depth), both shaped like ``disp``.

    scaled_disp = 1/max_depth + (1/min_depth - 1/max_depth) * disp and depth = 1 / scaled_disp,
    so disp 0 gives max_depth and disp 1 gives min_depth; depth is in the units of the bounds.
    """
    if not 0 < min_depth < max_depth:
        raise ValueError(f"need 0 < min_depth < max_depth, got {min_depth}, {max_depth}")
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    scaled_disp = min_disp + (max_disp - min_disp) * disp
    return scaled_disp, 1.0 / scaled_disp


# --------------------------------------------------------------------------------------------
# Pose decoder
# --------------------------------------------------------------------------------------------

class PoseDecoder(nn.Module):
    """Regresses one relative pose from the last encoder feature map (monodepth2's layout).

    1x1 squeeze conv (512 -> 256) + ReLU, two 3x3 convs (256) + ReLU, 1x1 conv to 6, mean over
    H and W, times ``scale``. The small output scale keeps the initial poses near identity, so
    the first warps are sensible and training does not start from wild motions.

    forward(features: the encoder's 5 maps) -> (axis_angle (B, 3), translation (B, 3)).
    """

    def __init__(self, num_ch_enc=ResNet18Encoder.num_ch_enc, *, scale: float = 0.01):
        # No ``frames`` argument: the layers do not depend on how many frames the encoder
        # stacked. ``scale`` is keyword-only so a frame count passed by position fails loudly.
        super().__init__()
        self.scale = scale
        self.squeeze = nn.Conv2d(num_ch_enc[-1], 256, 1)
        self.conv1 = nn.Conv2d(256, 256, 3, 1, 1)
        self.conv2 = nn.Conv2d(256, 256, 3, 1, 1)
        self.out = nn.Conv2d(256, 6, 1)

    def forward(self, features: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        x = F.relu(self.squeeze(features[-1]))
        x = F.relu(self.conv1(x))
        x = F.relu(self.conv2(x))
        pose = self.scale * self.out(x).mean(dim=(2, 3))  # (B, 6)
        return pose[:, :3], pose[:, 3:]


# --------------------------------------------------------------------------------------------
# The two networks the trainer uses
# --------------------------------------------------------------------------------------------

class DepthNet(nn.Module):
    """ResNet18Encoder + DepthDecoder.

    forward(img (B, in_channels, H, W)) -> {s: disp (B, 1, H / 2**s, W / 2**s)} for s in scales.
    """

    def __init__(self, in_channels: int = 1, scales=(0, 1, 2, 3)):
        super().__init__()
        self.encoder = ResNet18Encoder(in_channels)
        self.decoder = DepthDecoder(self.encoder.num_ch_enc, scales)

    def forward(self, img: torch.Tensor) -> dict[int, torch.Tensor]:
        return self.decoder(self.encoder(img))


class PoseNet(nn.Module):
    """ResNet18Encoder over ``frames`` frames stacked on channels + PoseDecoder.

    forward(frame_a, frame_b) with each frame (B, in_channels_per_frame, H, W)
    -> (axis_angle (B, 3), translation (B, 3)). The frames are concatenated in the order given;
    load ImageNet weights with ``load_pretrained(net.encoder, path, frames=net.frames)``.
    """

    def __init__(self, in_channels_per_frame: int = 1, frames: int = 2, scale: float = 0.01):
        super().__init__()
        if frames < 1:
            raise ValueError(f"frames must be at least 1, got {frames}")
        self.frames = frames
        self.in_channels_per_frame = in_channels_per_frame
        self.encoder = ResNet18Encoder(in_channels_per_frame * frames)
        self.decoder = PoseDecoder(self.encoder.num_ch_enc, scale=scale)

    def forward(self, *frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if len(frames) != self.frames:
            raise ValueError(f"PoseNet expects {self.frames} frames, got {len(frames)}")
        for f in frames:
            _check_image(f, self.in_channels_per_frame)
        return self.decoder(self.encoder(torch.cat(frames, dim=1)))


class DepthPoseModel(nn.Module):
    """The depth and pose networks together, as every method trains them.

    forward(batch) with batch["prev"], ["target"], ["next"] (B, C, H, W) in [0, 1] (or
    batch["aug_prev"], ... where present: the networks see the augmented frames)
    -> (disps {s: (B, 1, H/2^s, W/2^s)} of the target, poses {"prev": T_prev_t, "next": T_next_t}
    (B, 4, 4), each mapping target-frame points into that source frame).

    The pose network always sees a pair in temporal order (earlier, later) and predicts
    T_later_earlier; for t-1 that is T_t_prev, inverted to T_prev_t.

    learned_light: also hold a train.lighting.LearnedSpotProfile as ``light`` (``--light
    learned``), fitted with the networks by the light-aware loss and saved in the state_dict
    (keys light.*); forward does not use it.
    """

    def __init__(self, channels: str = "red", scales=(0, 1, 2, 3), learned_light: bool = False):
        super().__init__()
        c = select_channels(torch.zeros(3, 1, 1), channels).shape[0]
        self.channels = channels
        self.depth = DepthNet(c, scales)
        self.pose = PoseNet(c, frames=2)
        self.light = LearnedSpotProfile() if learned_light else None

    def forward(self, batch: Mapping[str, torch.Tensor]):
        prev, target, nxt = self._inputs(batch)
        return self.depth(target), self._poses(prev, target, nxt)

    def poses(self, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """forward's poses alone, without running the depth network."""
        return self._poses(*self._inputs(batch))

    def _inputs(self, batch: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        # the augmented frames when the dataset made them: augmentation is for the networks'
        # eyes only, the losses compare the clean prev/target/next
        return tuple(normalise_input(batch.get("aug_" + k, batch[k]), self.channels)
                     for k in ("prev", "target", "next"))

    def _poses(self, prev: torch.Tensor, target: torch.Tensor, nxt: torch.Tensor) -> dict[str, torch.Tensor]:
        return {"prev": pose_vec_to_mat(*self.pose(prev, target), invert=True),
                "next": pose_vec_to_mat(*self.pose(target, nxt))}
