"""Render speed: the whole `endosim render` command against bare `mi.render` for the same frames.

Runs `endosim render --n N` (default scene, default samples per pixel) in a fresh process and
times it from start to exit, start-up included. Then builds the same scene in this process and
times `mi.render` alone (RGB only: no depth pass, no tone-mapping, no files) over the same N
poses. Prints both, the frame rates and their ratio (target: at most 1.25), from one run.

    .venv/bin/python benchmarks/render_speed.py [--n 500] [--scene stomach] [--spp N] [--size WxH]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--scene", default="stomach")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--spp", type=int)
    ap.add_argument("--size")
    args = ap.parse_args()
    extra = (["--spp", str(args.spp)] if args.spp else []) + (["--size", args.size] if args.size else [])
    endosim = Path(sys.executable).with_name("endosim")

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "seq"
        t0 = time.perf_counter()
        subprocess.run([str(endosim), "render", "--n", str(args.n), "--scene", args.scene,
                        "--seed", str(args.seed), "--out", str(out), "--quiet", *extra], check=True)
        whole = time.perf_counter() - t0

        from endosim import config, format as fmt
        from sim import render
        from sim.generate import build_subject, frame_seed, make_renderer
        cfg = config.load(args.scene)
        if args.spp:
            cfg = config.replace(cfg, "render", spp=args.spp)
        if args.size:
            w, h = (int(x) for x in args.size.split("x"))
            cfg = config.replace(cfg, "camera", width=w, height=h)
        seq = fmt.read_sequence(out)
        subject = build_subject(cfg, args.seed, args.n)      # the same draws as the command
        assert np.allclose(subject.poses, seq.poses, atol=1e-9)   # poses.txt is text
        r = make_renderer(cfg, subject)
        r.set_pose(seq.poses[0])
        r.rgb(seed=0)                                   # JIT compilation, as the command pays once
        bare = 0.0
        for i, pose in enumerate(seq.poses):
            r.set_pose(pose)
            t = time.perf_counter()
            r.rgb(seed=frame_seed(args.seed, i))
            bare += time.perf_counter() - t

    n = args.n
    cam, st, albedo = cfg.camera, subject.lumen, subject.albedo
    print(f"scene {args.scene}, {n} frames, {cam.width}x{cam.height}, {cfg.render.spp} spp, "
          f"variant {render.variant()}, mesh {len(st.faces)} faces, texture {albedo.shape[1]}x{albedo.shape[0]}")
    print(f"endosim render (whole command): {whole:7.2f} s  {n / whole:6.2f} frames/s")
    print(f"bare mi.render, same frames   : {bare:7.2f} s  {n / bare:6.2f} frames/s")
    print(f"ratio whole / bare            : {whole / bare:7.3f}   (target <= 1.25)")


if __name__ == "__main__":
    main()
