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
        from sim import camera, render
        from sim.anatomy import make_stomach
        from sim.generate import frame_seed
        from sim.texture import make_albedo
        cfg = config.load(args.scene)
        if args.spp:
            cfg = config.replace(cfg, "render", spp=args.spp)
        if args.size:
            w, h = (int(x) for x in args.size.split("x"))
            cfg = config.replace(cfg, "camera", width=w, height=h)
        seq = fmt.read_sequence(out)
        # the same stomach and texture as the command (same draws from the same seed)
        rng = np.random.default_rng(args.seed)
        st = make_stomach(cfg.anatomy, rng)
        circumference = 2 * np.pi * float(np.median(st.wall_min))
        length = float(st.arc[-1] - st.arc[0])
        albedo = make_albedo(cfg.texture, rng, (circumference / cfg.texture.height, length / cfg.texture.width))
        cam = cfg.camera
        r = render.Renderer(render.MeshData(st.vertices, st.faces, st.uv), albedo,
                            camera.intrinsics(cam.width, cam.height, cam.fov_deg),
                            cam.width, cam.height, cfg.light, cfg.render)
        r.set_pose(seq.poses[0])
        r.rgb(seed=0)                                   # JIT compilation, as the command pays once
        bare = 0.0
        for i, pose in enumerate(seq.poses):
            r.set_pose(pose)
            t = time.perf_counter()
            r.rgb(seed=frame_seed(args.seed, i))
            bare += time.perf_counter() - t

    n = args.n
    print(f"scene {args.scene}, {n} frames, {cam.width}x{cam.height}, {cfg.render.spp} spp, "
          f"variant {render.variant()}, mesh {len(st.faces)} faces, texture {albedo.shape[1]}x{albedo.shape[0]}")
    print(f"endosim render (whole command): {whole:7.2f} s  {n / whole:6.2f} frames/s")
    print(f"bare mi.render, same frames   : {bare:7.2f} s  {n / bare:6.2f} frames/s")
    print(f"ratio whole / bare            : {whole / bare:7.3f}   (target <= 1.25)")


if __name__ == "__main__":
    main()
