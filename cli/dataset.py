"""`endosim dataset`: one sequence per subject, each its own stomach (render's flags apply)."""

from __future__ import annotations

from pathlib import Path

from cli import argtypes, checks, render
from endosim import EndosimError

__all__ = ["add", "check", "run"]


def add(sub) -> None:
    d = sub.add_parser("dataset", help="render one sequence per subject", description=(
        "Render subject_1 ... subject_K, each a different stomach (seed + k). With --shard I/N "
        "only subjects k with (k - 1) %% N == I are rendered, so N array jobs running the same "
        "command build one dataset without coordination."))
    d.add_argument("--subjects", type=int, default=6, help="number of subjects (default 6)")
    d.add_argument("--n", type=int, default=500, help="frames per subject (default 500)")
    d.add_argument("--out", required=True, help="dataset folder")
    d.add_argument("--seed", type=int, default=0, help="subject k gets seed + k (default 0)")
    d.add_argument("--workers", type=int, default=1, help="parallel render processes (default 1)")
    d.add_argument("--shard", type=argtypes.shard, metavar="I/N", help="render only shard I of N (0-based)")
    render.scene_args(d)
    d.set_defaults(func=run, check=check)


def check(a) -> None:
    render.check(a)
    checks.int_range("--subjects", a.subjects, 1, checks.MAX_SUBJECTS)
    checks.int_range("--workers", a.workers, 1, checks.MAX_WORKERS)
    if a.seed + a.subjects > checks.MAX_SEED:
        raise EndosimError(f"--seed {a.seed} + --subjects {a.subjects} exceeds the largest seed {checks.MAX_SEED}")
    from endosim import format as fmt  # light: numpy and Pillow
    if fmt.is_sequence(a.out) or fmt.is_incomplete(a.out):
        raise EndosimError(f"--out {a.out} holds a sequence, not a dataset: subject folders written "
                           "inside it would hide in it; choose another --out")


def run(args) -> None:
    from endosim import config
    from sim.dataset import generate_dataset
    cfg = render.scene_config(args)
    with config.naming_scene(args.scene):
        for report in generate_dataset(cfg, Path(args.out), args.subjects, args.n, seed=args.seed,
                                       workers=args.workers, shard=args.shard,
                                       overwrite=args.overwrite, progress=not args.quiet,
                                       channels=render.parse_channels(args.channels)):
            print(render.report_line(report), flush=True)
