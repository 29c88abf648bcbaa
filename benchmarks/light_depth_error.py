"""Does the known-light model still help when its depth is wrong? (docs/results.md: `self+light`
was worse than `self` in the medium ablation, and a self-supervised run's depth stays rough.)

On the light-model gate's spotlit scene (tests/light_scene.py) every pair t, t + gap is warped
with the TRUE pose but a DEGRADED target depth, once plainly and once relit by
train.lighting.compensate, which then also takes its distances and normals from that depth, as
it does in training. Two kinds of error, each at a few strengths:

- `noise s`: the depth times exp(s * f), f a smooth zero-mean unit-std field (features ~1/8 of
  the image) drawn per frame: wrong distances and tilted normals;
- `blur p`: the depth blurred by a Gaussian of p pixels: right distances, flattened folds.

Printed per row: a1 of the degraded depth against the truth (the share of pixels within a
factor 1.25), and the mean |warped - target| (sRGB, [0, 1]) plain and relit, over the pixels both
keep. Where relit >= plain, the model adds more error than it removes.

    .venv/bin/python benchmarks/light_depth_error.py [--gap 4] [--seed 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from endosim import format as fmt  # noqa: E402
from light_scene import exposure_ratio, load_pair, occlusion_free, render_light_scene  # noqa: E402
from train.geometry import warp  # noqa: E402
from train.lighting import Compensation, SpotLight, compensate  # noqa: E402

DEGRADATIONS = [("truth", 0.0), ("noise", 0.05), ("noise", 0.1), ("noise", 0.2), ("noise", 0.3),
                ("blur", 2.0), ("blur", 4.0), ("blur", 8.0)]


def smooth_field(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Zero-mean, unit-std smooth random field with features ~1/8 of the image."""
    white = rng.standard_normal((h, w))
    fy, fx = np.fft.fftfreq(h)[:, None] * 8.0, np.fft.fftfreq(w)[None, :] * 8.0
    field = np.real(np.fft.ifft2(np.fft.fft2(white) * np.exp(-(fx ** 2 + fy ** 2) * 40.0)))
    return (field - field.mean()) / field.std()


def gaussian_blur(depth: np.ndarray, sigma_px: float) -> np.ndarray:
    """Blur valid depth only (normalised convolution), keeping 0 where there is no surface."""
    from scipy.ndimage import gaussian_filter
    valid = (depth > 0).astype(float)
    blurred = gaussian_filter(depth * valid, sigma_px) / np.maximum(gaussian_filter(valid, sigma_px), 1e-9)
    return np.where(valid > 0, blurred, 0.0)


def degrade(depth: torch.Tensor, kind: str, strength: float, rng: np.random.Generator) -> torch.Tensor:
    d = depth[0, 0].numpy()
    if kind == "noise":
        d = d * np.exp(strength * smooth_field(rng, *d.shape))
    elif kind == "blur":
        d = gaussian_blur(d, strength)
    return torch.from_numpy(d)[None, None]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gap", type=int, default=4)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        seq = fmt.read_sequence(render_light_scene(Path(tmp) / "spot", "spot", seed=args.seed, frames=13))
        comp = Compensation.for_meta(SpotLight.from_meta(seq.meta["light"]), seq.meta)
        print(f"light model with a wrong depth: tests/light_scene.py, {seq.width}x{seq.height}, "
              f"{len(seq)} frames, gap {args.gap}, true pose; mean |warped - target|")
        print("| depth | a1 | plain | relit | relit / plain |\n|---|---|---|---|---|")
        for kind, strength in DEGRADATIONS:
            rng = np.random.default_rng(args.seed)
            plain_sum = relit_sum = 0.0
            hits = pixels = n = 0
            for t in range(len(seq) - args.gap):
                tgt, src, d_t, T, K, d_s = load_pair(seq, t, t + args.gap)
                bad = degrade(d_t, kind, strength, rng)
                surface = d_t > 0
                ratio = torch.maximum(bad / d_t.clamp(min=1e-9), d_t / bad.clamp(min=1e-9))
                hits += int((ratio[surface] < 1.25).sum())
                pixels += int(surface.sum())
                relit, valid = compensate(tgt, src, bad, T, K, comp, exposure_ratio(seq, t, t + args.gap))
                plain, ok = warp(src, bad, T, K)
                m = (valid & ok & occlusion_free(d_t, d_s, T, K)).expand_as(tgt)
                plain_sum += float((plain - tgt).abs()[m].sum())
                relit_sum += float((relit - tgt).abs()[m].sum())
                n += int(m.sum())
            label = "truth" if kind == "truth" else f"{kind} {strength:g}"
            plain_err, relit_err = plain_sum / n, relit_sum / n
            print(f"| {label} | {hits / pixels:.3f} | {plain_err:.4f} | {relit_err:.4f} | "
                  f"{relit_err / plain_err:.2f} |", flush=True)


if __name__ == "__main__":
    main()
