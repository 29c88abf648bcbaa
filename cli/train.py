"""`endosim train`: depth and pose networks with one of the paper's losses."""

from __future__ import annotations

import math
import time
from pathlib import Path

from cli import argtypes, checks
from endosim import EndosimError, outputs, resources
from train.methods import METHODS  # torch-free: the names only
from train.options import CHANNELS, LIGHTS, PRESET_NAMES

__all__ = ["WEIGHT_RULES", "add", "parse_weights", "check", "run"]

# `--weight NAME=VALUE`: the loss constants (train.losses.LossWeights, whose fields these are;
# tests/test_robustness.py checks that they agree) and the range each takes. alpha mixes SSIM
# and L1 (eq. 1); the others scale a term, and a negative one would reward that term's error.
MAX_WEIGHT = 1e6
WEIGHT_RULES = {
    "alpha": (lambda v: 0 <= v <= 1, "in [0, 1] (the SSIM share of the photometric error)"),
    **{name: (lambda v: 0 <= v <= MAX_WEIGHT, f"in [0, {MAX_WEIGHT:g}]")
       for name in ("smoothness", "gamma", "psi", "zeta", "theta")},
}

# train's flags -> the TrainConfig fields they set: what --resume must find unchanged
TRAIN_FLAG_FIELDS = {"lr": ("lr",), "batch_size": ("batch_size",), "weight": ("weights",),
                     "size": ("width", "height"), "channels": ("channels",), "seed": ("seed",),
                     "stride": ("stride",), "stride_warmup": ("stride_warmup",),
                     "steps_per_epoch": ("steps_per_epoch",), "light": ("light",), "pretrained": ("pretrained",),
                     "val": ("val",), "val_every": ("val_every",)}


def add(sub) -> None:
    t = sub.add_parser("train", help="train depth and pose networks with one of the paper's losses",
                       description="Train the depth and pose networks with the self-supervised, "
                       "direct or generalized loss. A checkpoint per epoch (RUN/last.pt); --resume continues.")
    t.add_argument("--method", required=True, choices=METHODS)
    t.add_argument("--data", required=True, nargs="+", help="sequence or dataset folders")
    t.add_argument("--out", required=True, help="run folder")
    t.add_argument("--preset", default="paper", choices=PRESET_NAMES)
    t.add_argument("--resume", action="store_true", help="continue RUN/last.pt")
    t.add_argument("--epochs", type=int)
    t.add_argument("--steps-per-epoch", type=int, help="0 = the whole dataset")
    t.add_argument("--batch-size", type=int)
    t.add_argument("--lr", type=float)
    t.add_argument("--size", type=argtypes.size, metavar="WxH", help="training size, divisible by 32")
    t.add_argument("--channels", choices=CHANNELS, help="network input (default red)")
    t.add_argument("--stride", type=int, help="sources at t - stride and t + stride (default 1)")
    t.add_argument("--stride-warmup", type=argtypes.strides, metavar="S,S,...", help="a stride curriculum: the "
                   "strides of the first epochs, one each, before --stride (e.g. 4,4,7,7,10; 'none': no "
                   "warm-up; default: the preset's)")
    t.add_argument("--pretrained", metavar="FILE", help="local torchvision ResNet-18 state_dict")
    t.add_argument("--weight", action="append", metavar="NAME=VALUE",
                   help="change a loss constant: alpha, smoothness (lambda), gamma, psi, zeta, theta")
    t.add_argument("--light", choices=LIGHTS,
                   help="light-aware photometric terms (docs/light.md): off (default, the paper), "
                   "known (the spotlight in the data's meta.json), learned (fit its profile)")
    t.add_argument("--val", metavar="DIR", nargs="+", help="validation sequence or dataset folders (with "
                   "depth and poses): learning curves in RUN/val.csv and RUN/curves.png (docs/ablation.md)")
    t.add_argument("--val-every", type=int, metavar="N", help="score --val every N steps and after the "
                   "last (default: a quarter of an epoch)")
    t.add_argument("--seed", type=int)
    t.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:1 ...")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=run, check=check)


def parse_weights(pairs: list[str] | None) -> dict[str, float]:
    """['gamma=30', 'theta=160'] -> {'gamma': 30.0, 'theta': 160.0}; EndosimError naming the
    pair for an unknown name, a value that is not a number, or one outside its range."""
    changes = {}
    for pair in pairs or []:
        key, _, value = pair.partition("=")
        if key not in WEIGHT_RULES:
            raise EndosimError(f"--weight {pair}: unknown weight '{key}'; valid: {', '.join(WEIGHT_RULES)}")
        try:
            number = float(value)
        except ValueError:
            raise EndosimError(f"--weight {pair}: '{value}' is not a number") from None
        rule, what = WEIGHT_RULES[key]
        if not (math.isfinite(number) and rule(number)):
            raise EndosimError(f"--weight {pair}: {key} must be a finite number {what}, got {value}")
        changes[key] = number
    return changes


def check(a) -> None:
    parse_weights(a.weight)
    checks.paths("--data", a.data)
    checks.folders("--val", a.val)
    checks.int_range("--val-every", a.val_every, 1, 10 ** 9)
    if a.val_every is not None and not a.val and not a.resume:
        raise EndosimError(f"--val-every {a.val_every} needs --val (the folders to score)")
    checks.path("--out", a.out)
    checks.int_range("--epochs", a.epochs, 1, 100_000)
    checks.int_range("--steps-per-epoch", a.steps_per_epoch, 0, 10 ** 9)
    checks.int_range("--batch-size", a.batch_size, 1, 65536)
    checks.positive("--lr", a.lr)
    checks.int_range("--stride", a.stride, 1, 10_000)
    checks.int_range("--seed", a.seed, 0, checks.MAX_SEED)
    checks.path("--pretrained", a.pretrained)
    if a.size:
        batch = a.batch_size or 1
        resources.require_memory(batch * a.size[0] * a.size[1] * resources.BYTES_PER_TRAIN_PIXEL,
                                 f"training at --size {a.size[0]}x{a.size[1]} with batch {batch}")
    checks.check_device("--device", a.device)
    outputs.refuse_unusable(a.out, [*a.data, *(a.val or []), a.pretrained])
    if Path(a.out).exists() and not Path(a.out).is_dir():
        raise EndosimError(f"--out {a.out}: exists and is not a folder; --out names the run folder")


def _weights(pairs: list[str] | None):
    """['gamma=30', 'theta=160'] -> LossWeights with those changed (the paper's defaults else)."""
    from train.losses import LossWeights
    changes = parse_weights(pairs)
    return LossWeights(**changes) if changes else None


def run(args) -> None:
    from train.config import make_config
    from train.trainer import train
    cfg = make_config(args.method, args.data, args.preset, epochs=args.epochs, weights=_weights(args.weight),
                      batch_size=args.batch_size, lr=args.lr, channels=args.channels,
                      seed=args.seed, stride=args.stride, stride_warmup=args.stride_warmup,
                      pretrained=args.pretrained,
                      steps_per_epoch=args.steps_per_epoch, light=args.light,
                      val=tuple(args.val) if args.val else None, val_every=args.val_every,
                      **({"width": args.size[0], "height": args.size[1]} if args.size else {}))
    given = {"--" + flag.replace("_", "-"): fields for flag, fields in TRAIN_FLAG_FIELDS.items()
             if getattr(args, flag) is not None}
    t0 = time.perf_counter()
    summary = train(cfg, args.out, resume=args.resume, device=args.device, progress=not args.quiet, given=given)
    print(f"trained {args.method} for {summary['epochs']} epochs ({summary['steps']} steps) in "
          f"{time.perf_counter() - t0:.0f} s: {args.out}/last.pt, log.jsonl, losses.png"
          f"{', val.csv, curves.png' if (Path(args.out) / 'val.csv').is_file() else ''}; "
          f"last loss {summary['terms'].get('total', float('nan')):.4f}")
