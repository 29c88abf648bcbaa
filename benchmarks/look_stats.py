"""Look statistics of rendered frames against real endoscopy (issue 18's table).

Renders `--n` frames (default 40) of each preset at a reduced size and prints, over all their
pixels inside the lens mask (the scope's black border excluded; every pixel without one):

- highlight fraction: every channel above 0.85 and HSV saturation below 0.25;
- luminance p5 / p95: Rec. 709 luma 0.2126 R' + 0.7152 G' + 0.0722 B' of the 8-bit sRGB values
  scaled to [0, 1], percentiles over the pixels;
- median HSV saturation (max - min) / max of those values (0 where max is 0);
- median G/R of those values (pixels with R > 0).

Targets (issue 18, over 40 default frames): luminance p95 0.6-0.85, p5 at most 0.2, highlight
fraction 0.1 %-2 %, median saturation 0.35-0.55.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/look_stats.py [--n 40] [--size WxH] [--spp N] [--scenes ...]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from endosim import config, format as fmt

# (preset, seed): the stomach_random row is seed 4
CASES = [("stomach", 1), ("stomach_random", 4), ("colon", 1), ("colon_random", 4)]
TABLE_HEADER = ("| frames | highlight fraction | luminance p5 | luminance p95 | median saturation "
                "| median G/R |\n|---|---|---|---|---|---|")


def look_stats(images: list[np.ndarray], masks: list[np.ndarray] | None = None) -> dict:
    """The table's statistics over (H, W, 3) uint8 frames, pixels where the (H, W) bool masks
    are true (all pixels when masks is None)."""
    px = []
    for k, img in enumerate(images):
        x = img.astype(np.float64) / 255.0
        px.append(x.reshape(-1, 3) if masks is None else x[masks[k]])
    x = np.concatenate(px)
    hi, lo = x.max(axis=1), x.min(axis=1)
    sat = np.where(hi > 0, (hi - lo) / np.where(hi > 0, hi, 1.0), 0.0)
    luma = x @ np.array([0.2126, 0.7152, 0.0722])
    red = x[:, 0] > 0
    return {"highlight": float(np.mean((lo > 0.85) & (sat < 0.25))),
            "p5": float(np.percentile(luma, 5)), "p95": float(np.percentile(luma, 95)),
            "saturation": float(np.median(sat)),
            "g_over_r": float(np.median(x[red, 1] / x[red, 0])) if red.any() else float("nan")}


def sequence_stats(path: Path) -> dict:
    seq = fmt.read_sequence(path)
    mask = fmt.image_mask(seq.meta) if hasattr(fmt, "image_mask") else None
    images = [seq.rgb(i) for i in range(len(seq))]
    return look_stats(images, None if mask is None else [mask] * len(images))


def row(name: str, s: dict) -> str:
    return (f"| {name} | {100 * s['highlight']:.1f} % | {s['p5']:.2f} | {s['p95']:.2f} | "
            f"{s['saturation']:.2f} | {s['g_over_r']:.2f} |")


def main() -> None:
    from sim.generate import generate_sequence
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--size", help="W x H (default: the preset's own, 288 x 256)")
    ap.add_argument("--spp", type=int, help="samples per pixel (default: the preset's own, 16)")
    ap.add_argument("--scenes", nargs="*", help="presets (default: stomach, stomach_random, colon, colon_random)")
    args = ap.parse_args()
    cases = [(s, seed) for s, seed in CASES if not args.scenes or s in args.scenes]
    print(f"{args.n} frames, size {args.size or 'of the preset'}, spp {args.spp or 'of the preset'}\n")
    print(TABLE_HEADER)
    with tempfile.TemporaryDirectory() as tmp:
        for scene, seed in cases:
            cfg = config.load(scene)
            if args.size:
                w, h = (int(v) for v in args.size.lower().split("x"))
                cfg = config.replace(cfg, "camera", width=w, height=h)
            if args.spp:
                cfg = config.replace(cfg, "render", spp=args.spp)
            out = Path(tmp) / scene
            generate_sequence(cfg, seed, out, args.n, progress=False)
            print(row(f"endosim `{scene}`, seed {seed}", sequence_stats(out)), flush=True)


if __name__ == "__main__":
    main()
