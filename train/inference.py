"""Depth from a trained checkpoint, in millimetres, for evaluation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from endosim import EndosimError, format as fmt
from train.config import config_from_dict
from train.data import load_depth, load_image
from train.networks import DepthPoseModel, disp_to_depth, normalise_input

__all__ = ["load_checkpoint", "predict_depths", "depth_mm"]


def load_checkpoint(path: str | Path, device: str = "cpu"):
    """(model in eval mode, TrainConfig, depth_scale mm) from a trainer checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise EndosimError(f"{path}: checkpoint not found")
    try:
        state = torch.load(path, map_location=device, weights_only=False)
        cfg = config_from_dict(state["config"])
    except Exception as e:   # noqa: BLE001  (any unreadable file gets the same one-line error)
        raise EndosimError(f"{path}: not an endosim checkpoint ({type(e).__name__}: {e})") from None
    model = DepthPoseModel(cfg.channels, cfg.scales, learned_light=cfg.light == "learned").to(device)
    model.load_state_dict(state["model"])
    return model.eval(), cfg, float(state["depth_scale"])


@torch.no_grad()
def predict_depths(model, cfg, depth_scale: float, seq_path: str | Path, batch: int = 8,
                   device: str = "cpu") -> tuple[np.ndarray, np.ndarray]:
    """(predicted, reference) depth (N, H, W) mm of every frame, at the training size."""
    seq = fmt.read_sequence(seq_path)
    size = (cfg.width, cfg.height)
    preds, refs = [], []
    for start in range(0, len(seq), batch):
        idx = range(start, min(start + batch, len(seq)))
        x = torch.stack([load_image(seq, i, cfg.channels, size) for i in idx]).to(device)
        preds.append(depth_mm(model, cfg, depth_scale, x))
        refs.append(torch.stack([load_depth(seq, i, size)[0] for i in idx]).numpy())
    return np.concatenate(preds), np.concatenate(refs)


@torch.no_grad()
def depth_mm(model, cfg, depth_scale: float, x: torch.Tensor) -> np.ndarray:
    """(B, H, W) predicted depth in mm of images x (B, C, H, W) as load_image gives them."""
    disp = model.depth(normalise_input(x, cfg.channels))[0]
    return disp_to_depth(disp, cfg.min_depth, cfg.max_depth)[1][:, 0].cpu().numpy() * depth_scale
