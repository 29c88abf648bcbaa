"""`endosim render`: one sequence. Also what `endosim dataset` shares with it: the scene flags,
the scene config they make, `--channels` and the report line."""

from __future__ import annotations

import argparse
from pathlib import Path

from cli import argtypes, checks
from endosim import EndosimError, outputs

__all__ = ["scene_args", "scene_config", "parse_channels", "report_line", "add", "check", "run"]


def scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", default="stomach",
                   help="preset name (stomach, stomach_flat, ...) or path to a .toml scene file")
    p.add_argument("--size", type=argtypes.size, metavar="WxH", help="image size, e.g. 288x256 (scene default)")
    p.add_argument("--spp", type=int, metavar="N", help="samples per pixel (scene default)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing sequence made with a different config")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--channels", metavar="LIST", default="",
                   help="optional ground truth to write too, comma-separated: normals, flow, occlusion "
                        "(docs/channels.md)")


def scene_config(args):
    from endosim import config
    changes = {}
    if args.size:
        changes["camera"] = {"width": args.size[0], "height": args.size[1]}
    if args.spp is not None:
        changes["render"] = {"spp": args.spp}
    # the memory estimate once, at the sizes the job runs at (not the scene's own camera)
    cfg = config.load(args.scene, memory=not changes)
    return config.override(cfg, changes) if changes else cfg


def parse_channels(text: str | None) -> tuple[str, ...]:
    """``--channels normals,flow`` -> the channels in format order; EndosimError naming a bad
    value. An empty (default) value asks for none."""
    from endosim.format import CHANNELS  # light: numpy and Pillow
    names = [c.strip() for c in (text or "").split(",")]
    if not any(names):
        return ()
    for name in names:
        if name not in CHANNELS:
            what = "an empty name" if not name else f"unknown channel '{name}'"
            raise EndosimError(f"--channels {text}: {what}; choose from {', '.join(CHANNELS)} (comma-separated)")
    return tuple(c for c in CHANNELS if c in names)


def report_line(r) -> str:
    if r.rendered == 0:
        return f"{r.path}: already complete ({r.frames} frames), nothing to do"
    resumed = f", resumed: {r.frames - r.rendered} were there" if r.rendered < r.frames else ""
    return (f"wrote {r.rendered} frames to {r.path} in {r.seconds:.1f} s "
            f"({r.rendered / r.seconds:.1f} frames/s, {r.variant}{resumed})")


def add(sub) -> None:
    r = sub.add_parser("render", help="render one sequence", description=(
        "Render one sequence (sequence format v1). Re-running the same command resumes an "
        "interrupted render; a folder made with another config is refused unless --overwrite."))
    r.add_argument("--n", type=int, default=500, help="number of frames (default 500)")
    r.add_argument("--out", help="output folder (default out/<scene>_seed<seed>)")
    r.add_argument("--seed", type=int, default=1, help="subject and trajectory seed (default 1)")
    scene_args(r)
    r.set_defaults(func=run, check=check)


def check(a) -> None:
    parse_channels(a.channels)
    checks.int_range("--n", a.n, 1, checks.MAX_FRAMES)
    checks.int_range("--seed", a.seed, 0, checks.MAX_SEED)
    checks.path("--out", a.out)
    checks.path("--scene", a.scene)
    checks.int_range("--spp", a.spp, 1, 2 ** 62)      # the scene check then bounds it by memory
    checks.frames_memory(a.n, f"--n {a.n}")
    if a.out:
        outputs.refuse_unusable(a.out, [])


def run(args) -> None:
    from endosim import config
    from sim.generate import generate_sequence
    cfg = scene_config(args)
    out = Path(args.out or f"out/{cfg.name}_seed{args.seed}")
    with config.naming_scene(args.scene):
        report = generate_sequence(cfg, args.seed, out, args.n, overwrite=args.overwrite,
                                   progress=not args.quiet, channels=parse_channels(args.channels))
    print(report_line(report))
