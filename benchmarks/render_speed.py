"""Render speed and convergence: the whole `endosim render` command against bare `mi.render`.

1. Error versus samples per pixel, for each Mitsuba sampler: a few frames of the scene (8 by
   default, spread over the sequence) rendered with each sampler at each count it takes, encoded
   like the command's PNGs (exposure, tone curve, 8-bit sRGB, then intensities in [0, 1]), and
   the mean absolute error against an `independent` render of 256 spp of the same frames (16
   renders of 16 spp, other seeds, averaged). Each frame's exposure is metered on its
   reference (the command's loop smooths that metering over the frames before; 8 frames spread
   over the sequence have no such history, and both sides of the error get the same exposure).
   Also the mean time of one `mi.render` at each setting.
2. Speed: runs `endosim render --n N` (the scene's own sampler and spp unless --spp/--sampler
   say) in a fresh process, timed from start to exit, start-up included; then builds the same
   scene in this process and times `mi.render` alone (RGB only, through `Renderer.rgb` as the
   command calls it: same integrator, sampler and spp; no depth pass, no tone-mapping, no
   files) over the same N poses. Prints both, the frame
   rates and their ratio (aim: at most 1.25), --repeat times back to back.

    .venv/bin/python benchmarks/render_speed.py [--n 500] [--scene stomach] [--spp N]
        [--sampler NAME] [--size WxH] [--repeat 1] [--table-frames 8] [--no-table] [--no-speed]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TABLE_SPP = (1, 2, 3, 4, 8, 16)
REFERENCE_SPP, REFERENCE_RENDERS = 16, 16     # 256 spp, as 16 independent renders averaged


def scene_config(args):
    from endosim import config
    cfg = config.load(args.scene)
    if args.spp or args.sampler:
        cfg = config.replace(cfg, "render", spp=args.spp or cfg.render.spp,
                             sampler=args.sampler or cfg.render.sampler)
    if args.size:
        w, h = (int(x) for x in args.size.split("x"))
        cfg = config.replace(cfg, "camera", width=w, height=h)
    return cfg


def encoded(linear: np.ndarray, exposure: float, tone: tuple[float, float]) -> np.ndarray:
    """What the command writes for an unrandomised scene (exposure, tone curve, 8-bit sRGB), as
    intensities in [0, 1]."""
    from sim.generate import srgb_encode
    from sim.sensor import Sensor
    return srgb_encode(Sensor.from_drawn({}, exposure, None, tone).apply(linear, 0, 0)) / 255.0


def error_table(cfg, seed: int, n: int, frames: int) -> None:
    """Print the error-versus-spp table (module docstring, 1.)."""
    from endosim import config
    from sim.generate import build_subject, frame_seed, make_renderer, meter_exposure, tone_params
    subject = build_subject(cfg, seed, n)
    which = np.unique(np.linspace(0, n - 1, frames).astype(int))
    ref_cfg = config.replace(cfg, "render", sampler="independent", spp=REFERENCE_SPP)
    ref = make_renderer(ref_cfg, subject)
    tone = tone_params(cfg)
    reference, exposures = [], []
    for i in which:
        ref.set_pose(subject.poses[i])
        total = sum(ref.rgb(seed=frame_seed(seed + 1000 + k, int(i))) for k in range(REFERENCE_RENDERS))
        exposures.append(meter_exposure(total / REFERENCE_RENDERS, cfg))
        reference.append(encoded(total / REFERENCE_RENDERS, exposures[-1], tone))
    del ref
    print(f"\nmean absolute error vs an independent {REFERENCE_SPP * REFERENCE_RENDERS}-spp render, "
          f"{len(which)} frames (8-bit sRGB as [0, 1]); in brackets ms per mi.render")
    print("| sampler | " + " | ".join(f"{s} spp" for s in TABLE_SPP) + " |")
    print("|---|" + "---|" * len(TABLE_SPP))
    for sampler in config.SAMPLERS:
        cells = []
        for spp in TABLE_SPP:
            if not config.sampler_takes(sampler, spp):
                cells.append("")
                continue
            r = make_renderer(config.replace(cfg, "render", sampler=sampler, spp=spp), subject)
            r.set_pose(subject.poses[0])
            r.rgb(seed=0)                          # JIT compilation outside the timing
            err, seconds = [], 0.0
            for i, want, exposure in zip(which, reference, exposures):
                r.set_pose(subject.poses[i])
                t = time.perf_counter()
                img = r.rgb(seed=frame_seed(seed, int(i)))
                seconds += time.perf_counter() - t
                err.append(np.abs(encoded(img, exposure, tone) - want).mean())
            cells.append(f"{np.mean(err):.4f} ({1000 * seconds / len(which):.0f})")
        print(f"| {sampler} | " + " | ".join(cells) + " |")
    print()


def speed(cfg, args) -> tuple[float, float]:
    """(whole command seconds, bare mi.render seconds) for the same frames (docstring, 2.)."""
    from endosim import format as fmt
    from sim.generate import build_subject, frame_seed, make_renderer
    endosim = Path(sys.executable).with_name("endosim")
    r = cfg.render
    extra = ["--spp", str(r.spp)] + (["--size", args.size] if args.size else [])
    with tempfile.TemporaryDirectory() as tmp:
        scene = Path(tmp) / "scene.toml"   # the scene with this sampler, as a scene file
        scene.write_text(f'base = "{args.scene}"\n[render]\nsampler = "{r.sampler}"\n')
        out = Path(tmp) / "seq"
        t0 = time.perf_counter()
        subprocess.run([str(endosim), "render", "--n", str(args.n), "--scene", str(scene),
                        "--seed", str(args.seed), "--out", str(out), "--quiet", *extra], check=True,
                       stdout=subprocess.DEVNULL)
        whole = time.perf_counter() - t0
        seq = fmt.read_sequence(out)
        subject = build_subject(cfg, args.seed, args.n)      # the same draws as the command
        assert np.allclose(subject.poses, seq.poses, atol=1e-9)   # poses.txt is text
        renderer = make_renderer(cfg, subject)
        renderer.set_pose(seq.poses[0])
        renderer.rgb(seed=0)                             # JIT compilation, as the command pays once
        bare = 0.0
        for i, pose in enumerate(seq.poses):
            renderer.set_pose(pose)
            t = time.perf_counter()
            renderer.rgb(seed=frame_seed(args.seed, i))
            bare += time.perf_counter() - t
    return whole, bare


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--scene", default="stomach")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--spp", type=int)
    ap.add_argument("--sampler")
    ap.add_argument("--size")
    ap.add_argument("--repeat", type=int, default=1, help="speed runs, back to back")
    ap.add_argument("--table-frames", type=int, default=8)
    ap.add_argument("--no-table", action="store_true", help="skip the error-versus-spp table")
    ap.add_argument("--no-speed", action="store_true", help="only the error-versus-spp table")
    args = ap.parse_args()
    cfg = scene_config(args)

    from sim import render
    from sim.generate import build_subject
    st = build_subject(cfg, args.seed, 2)
    cam = cfg.camera
    print(f"scene {args.scene}, {cam.width}x{cam.height}, sampler {cfg.render.sampler} at "
          f"{cfg.render.spp} spp, variant {render.variant()}, mesh {len(st.lumen.faces)} faces, "
          f"texture {st.albedo.shape[1]}x{st.albedo.shape[0]}")
    if not args.no_table:
        error_table(cfg, args.seed, args.n, args.table_frames)
    if args.no_speed:
        return
    n = args.n
    print(f"| run | endosim render --n {n} (s) | frames/s | bare mi.render (s) | frames/s | ratio (aim <= 1.25) |")
    print("|---|---|---|---|---|---|")
    for k in range(args.repeat):
        whole, bare = speed(cfg, args)
        print(f"| {k + 1} | {whole:.2f} | {n / whole:.1f} | {bare:.2f} | {n / bare:.1f} | {whole / bare:.3f} |",
              flush=True)


if __name__ == "__main__":
    main()
