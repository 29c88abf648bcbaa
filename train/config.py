"""What a training run is told: TrainConfig, the presets, make_config, and the config's JSON
form that checkpoints and metrics.json record (config_to_dict, config_from_dict).

Apart from the trainer so that whatever reads a checkpoint (train.inference) needs the config,
not the training loop.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

from endosim import EndosimError, ParameterError
from train.losses import METHODS, LossWeights
from train.options import LIGHTS

__all__ = ["LIGHTS", "TrainConfig", "PRESETS", "make_config", "epoch_stride", "config_to_dict", "config_from_dict"]


@dataclass(frozen=True)
class TrainConfig:
    method: str
    data: tuple[str, ...]
    width: int = 288
    height: int = 256
    epochs: int = 100
    batch_size: int = 8            # the paper does not say; monodepth2 uses 12
    lr: float = 1e-4
    lr_decay_epoch: int = 50       # x0.1 after this many epochs (paper)
    channels: str = "red"
    min_depth: float = 0.1         # in units of depth_scale (the training data's median depth)
    max_depth: float = 10.0
    stride: int = 1                # sources at t - stride and t + stride (validation and eval use it)
    # A stride curriculum: the strides of the first epochs, one each, before `stride` (the
    # photometric pose signal is strong at short strides and weak at long ones, docs/ablation.md
    # "The pose signal"). A checkpoint without the key loads with (): every epoch at `stride`.
    stride_warmup: tuple[int, ...] = ()
    scales: tuple[int, ...] = (0, 1, 2, 3)
    weights: LossWeights = field(default_factory=LossWeights)
    augment: bool = True
    seed: int = 0
    steps_per_epoch: int = 0       # 0 = the whole dataset each epoch
    loader_workers: int = 0
    pretrained: str | None = None
    # Light-aware photometric terms (train.lighting, docs/light.md): "off" (the paper: plain
    # photometric constancy), "known" (the spot profile from the data's meta.json), "learned"
    # (a monotone profile fitted with the networks). A checkpoint without the key loads with "off".
    light: str = "off"
    light_gain: bool = True        # per-pair least-squares gain (auto-gain drift) when light is on
    light_lr_factor: float = 100.0  # the learned profile's lr is lr x this (few, slow parameters)
    # Learning curves (train.validation): validation sequence or dataset folders, scored every
    # val_every steps (0: a quarter of an epoch) and after the last. A checkpoint without it: ().
    val: tuple[str, ...] = ()
    val_every: int = 0


PRESETS = {
    # The paper's setting (Sec. III-A).
    "paper": dict(width=288, height=256, epochs=100, lr=1e-4, lr_decay_epoch=50, batch_size=8),
    # Sized to train one method in under 10 minutes on 2 CPU cores and still learn depth. A step
    # at 96 x 64 is 1.5-2.4 s on an AVX2 2-core machine, about a third of that with AVX-512
    # (benchmarks/train_speed.py, docs/benchmarks.md).
    "small": dict(width=96, height=64, epochs=5, lr=2e-4, lr_decay_epoch=4, batch_size=8,
                  steps_per_epoch=200, stride=2),
    # Sized to discriminate the methods (benchmarks/flow_budget.py, dataset seed 0, 160 x 128,
    # 600 frames): at stride 14 the median flow between a target and its sources is 10.9 px and
    # a 10 % depth error moves pixels by a median 0.35 px (stride 2: 1.6 px, 0.05 px). 400 steps of
    # 1.1-2.0 s on the AVX-512 2-core machine: the five rows x 3 seeds in about 3.3 hours; a step
    # is 3.6-6.2 s with AVX2 only (docs/benchmarks.md).
    "medium": dict(width=160, height=128, epochs=4, lr=2e-4, lr_decay_epoch=3, batch_size=8,
                   steps_per_epoch=100, stride=14),
    # A schedule that converges on 2 CPU cores (issue 29; docs/ablation.md "The converge
    # preset"): 96 x 64 for ~2.4x the steps of 160 x 128 in the same time, a stride curriculum
    # 4 -> 7 -> 10 -> 14 (the pose signal's cosine at identity: 0.65 at stride 4, 0.26 at 14),
    # 1500 steps, the lr cut tenfold for the last 400. About 45 minutes a plain row on the AVX2
    # 2-core machine (1.5-1.9 s a step, docs/benchmarks.md); the paper's losses and networks.
    "converge": dict(width=96, height=64, epochs=15, lr=2e-4, lr_decay_epoch=11, batch_size=8,
                     steps_per_epoch=100, stride=14, stride_warmup=(4, 4, 7, 7, 10)),
    # Seconds, for tests.
    "smoke": dict(width=64, height=64, epochs=1, lr=1e-4, lr_decay_epoch=1, batch_size=2,
                  steps_per_epoch=4, scales=(0, 1), augment=False),
}


def make_config(method: str, data: list[str], preset: str = "paper", **overrides) -> TrainConfig:
    """A TrainConfig from a preset plus explicit overrides (None values are ignored)."""
    if method not in METHODS:
        raise ParameterError("method", f"must be one of {', '.join(METHODS)}, got '{method}'")
    if preset not in PRESETS:
        raise ParameterError("preset", f"must be one of {', '.join(PRESETS)}, got '{preset}'")
    values = {**PRESETS[preset], **{k: v for k, v in overrides.items() if v is not None}}
    cfg = TrainConfig(method=method, data=tuple(map(str, data)), **values)
    if cfg.light not in LIGHTS:
        raise ParameterError("light", f"must be one of {', '.join(LIGHTS)}, got '{cfg.light}'")
    if cfg.width % 32 or cfg.height % 32:
        raise EndosimError(f"image size {cfg.width}x{cfg.height} must be divisible by 32")
    # At 1/32 scale the decoders' reflection padding needs 2 pixels (and BatchNorm 2 values)
    if cfg.width < 64 or cfg.height < 64:
        raise EndosimError(f"image size {cfg.width}x{cfg.height} must be at least 64x64 (2 pixels at the "
                           "networks' 1/32 scale)")
    if any(s < 1 for s in (cfg.stride, *cfg.stride_warmup)):
        raise ParameterError("stride", f"must be at least 1, got {cfg.stride} after warm-up {cfg.stride_warmup}")
    if len(cfg.stride_warmup) >= cfg.epochs:
        raise EndosimError(f"a stride warm-up of {len(cfg.stride_warmup)} epochs leaves none of the {cfg.epochs} "
                           f"at stride {cfg.stride}: train more epochs or shorten the warm-up")
    return cfg


def epoch_stride(cfg: TrainConfig, epoch: int) -> int:
    """The stride of epoch `epoch` (0-based): the warm-up's, then cfg.stride."""
    return cfg.stride_warmup[epoch] if epoch < len(cfg.stride_warmup) else cfg.stride


def config_to_dict(cfg: TrainConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def config_from_dict(d: dict) -> TrainConfig:
    d = dict(d)
    d["weights"] = LossWeights(**d["weights"])
    d["data"], d["scales"], d["val"] = tuple(d["data"]), tuple(d["scales"]), tuple(d.get("val", ()))
    d["stride_warmup"] = tuple(d.get("stride_warmup", ()))
    return TrainConfig(**d)
