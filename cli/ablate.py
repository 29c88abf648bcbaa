"""`endosim ablate`: the paper's ablation, or the same on any data (docs/ablation.md)."""

from __future__ import annotations

from cli import checks
from endosim import EndosimError, outputs
from train.methods import VARIANTS, parse_variants  # torch-free: the names only
from train.options import PRESET_NAMES
from train.sweep import KEYS as SWEEP_KEYS, parse_sweep, require_swept_row

__all__ = ["add", "check", "run"]


def add(sub) -> None:
    a = sub.add_parser("ablate", help="the paper's ablation: render subjects, train every method, tables")
    a.add_argument("--out", required=True)
    a.add_argument("--preset", default="small", choices=PRESET_NAMES)
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--seeds", type=int, default=1, help="train every method this many times, with "
                   "seeds --seed, --seed+1, ...; tables give mean ± std, verdicts bootstrap over them")
    a.add_argument("--train", metavar="DIR", nargs="+", help="train on these sequence or dataset "
                   "folders instead of rendering the paper's subjects (needs --test)")
    a.add_argument("--test", metavar="DIR", nargs="+", help="test sets (each a sequence or dataset)")
    a.add_argument("--val", metavar="DIR", nargs="+", help="with --train: validation sequence or dataset "
                   "folders for every run's learning curve (the paper's split renders subject 7)")
    a.add_argument("--methods", metavar="LIST", help="only these rows, comma-separated, e.g. "
                   f"direct,generalized (default: all of {', '.join(VARIANTS)}; the +light rows only "
                   "on spotlit training data); rows added later to the same --out reuse the finished ones")
    a.add_argument("--sweep", metavar="KEY=V1,V2,...", action="append",
                   help="one row per value of a loss weight or a training setting, for each row whose loss reads it "
                   f"(keys: {', '.join(SWEEP_KEYS)}; supervised_scale multiplies gamma, zeta and theta; zeta/theta "
                   "sets their ratio, their product kept); a figure of each metric against the value "
                   "(docs/ablation.md, Sweeps)")
    a.add_argument("--quiet", action="store_true")
    a.set_defaults(func=run, check=check)


def check(a) -> None:
    checks.path("--out", a.out)
    outputs.refuse_unusable(a.out, [*(a.train or []), *(a.test or []), *(a.val or [])])
    if a.val and not a.train:
        raise EndosimError("--val needs --train (without it, the paper's split renders its own validation subject)")
    checks.folders("--val", a.val)
    checks.int_range("--seed", a.seed, 0, checks.MAX_SEED)
    checks.int_range("--seeds", a.seeds, 1, 1000)
    if a.seed + a.seeds > checks.MAX_SEED:
        raise EndosimError(f"--seed {a.seed} + --seeds {a.seeds} exceeds the largest seed {checks.MAX_SEED}")
    checks.paths("--train", a.train)
    checks.paths("--test", a.test)     # --methods: run parses it first, before torch (train.methods)
    if a.sweep is not None:
        if len(a.sweep) > 1:
            raise EndosimError(f"--sweep given {len(a.sweep)} times ({'; '.join(a.sweep)}): one sweep per call "
                               "(rows of several sweeps can share an --out, one call each)")
        sweep = parse_sweep(a.sweep[0])
        rows = parse_variants(a.methods) if a.methods is not None else list(VARIANTS)
        require_swept_row(sweep, {row: VARIANTS[row]["method"] for row in rows})


def run(args) -> None:
    variants = parse_variants(args.methods) if args.methods is not None else None   # before torch
    sweep = parse_sweep(args.sweep[0]) if args.sweep is not None else None
    from train.ablate import ablate
    path = ablate(args.out, args.preset, seed=args.seed, variants=variants, seeds=args.seeds,
                  progress=not args.quiet, train_data=args.train, test_data=args.test, val_data=args.val,
                  sweep=sweep)
    print(f"wrote {path}")
