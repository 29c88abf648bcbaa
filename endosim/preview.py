"""Contact sheet: sampled frames of a sequence beside their colour-mapped depth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from endosim import ParameterError, format as fmt
from endosim.atomic import atomic_path

__all__ = ["colour_depth", "contact_sheet"]


def colour_depth(depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(H, W) mm -> (H, W, 3) uint8, turbo colour map, near (lo) red to far (hi) blue; 0 = black."""
    from matplotlib import colormaps
    x = np.clip((depth - lo) / max(hi - lo, 1e-6), 0.0, 1.0)
    rgb = (colormaps["turbo"](1.0 - x)[..., :3] * 255).astype(np.uint8)   # near = warm
    rgb[depth <= 0] = 0
    return rgb


def contact_sheet(seq_path: str | Path, output: str | Path, frames: int = 6) -> Path:
    """Write a PNG with `frames` evenly spaced frames, each row: RGB | depth, labelled. A sequence
    without depth maps (meta.json "depth": "none") gets a blank depth panel marked "no depth"."""
    if frames < 1:
        raise ParameterError("frames", f"must be at least 1, got {frames}")
    seq = fmt.read_sequence(seq_path)
    picks = np.unique(np.linspace(0, len(seq) - 1, min(frames, len(seq))).astype(int))
    depths = [seq.depth(i) for i in picks]
    valid = np.concatenate([d[d > 0] for d in depths]) if any((d > 0).any() for d in depths) else np.ones(1)
    lo, hi = np.percentile(valid, [1, 99])
    rows = []
    for i, d in zip(picks, depths):
        panel = colour_depth(d, lo, hi) if seq.has_depth else np.full((seq.height, seq.width, 3), 40, np.uint8)
        row = Image.fromarray(np.concatenate([seq.rgb(i), panel], axis=1))
        if not seq.has_depth:
            ImageDraw.Draw(row).text((seq.width + 4, seq.height // 2 - 5), "no depth", fill=(255, 255, 255))
        ImageDraw.Draw(row).text((4, 2), f"frame {i}  t={seq.timestamps[i]:.2f} s", fill=(255, 255, 255))
        rows.append(np.asarray(row))
    sheet = Image.fromarray(np.concatenate(rows, axis=0))
    legend = Image.new("RGB", (sheet.width, 18), (0, 0, 0))
    caption = (f"{seq.path.name}: depth colour map {lo:.0f} mm (red) to {hi:.0f} mm (blue), black = no surface"
               if seq.has_depth else f"{seq.path.name}: no depth (meta.json declares none)")
    ImageDraw.Draw(legend).text((4, 3), caption, fill=(255, 255, 255))
    out = Image.new("RGB", (sheet.width, sheet.height + legend.height))
    out.paste(sheet, (0, 0))
    out.paste(legend, (0, sheet.height))
    output = Path(output)
    with atomic_path(output) as tmp:
        out.save(tmp, format="PNG")
    return output
