"""Every command-line value checked against its documented range before any work or file.

`check_arguments(args)` runs once, in `endosim.cli.main`, after argparse and before the
subcommand: a value out of range is an EndosimError naming the flag, the value and the range,
so no command starts, imports mitsuba or torch, or writes a file with it. The scene's own values
are checked where the scene is loaded (`endosim.config.check`); the job's memory for its frame
count here (`endosim.resources`). The commands whose output is not a sequence also claim it
here (`endosim.outputs`): an output that is not their own earlier one, or lies inside an input,
is refused before work; `check_arguments` returns the claims for `endosim.cli.main` to enter
around the command.

`join_negative_values(argv, parser)` lets `--size -64x48` reach its type check (argparse would
otherwise take "-64x48" for an option and answer "expected one argument").
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

from endosim import EndosimError, outputs, resources

# Seeds feed numpy's SeedSequence, which takes any integer >= 0; int64 is what we promise.
MAX_SEED = 2 ** 63 - 1
# 10 million frames: 93 hours at 30 fps, far beyond any real sequence.
MAX_FRAMES = 10_000_000
MAX_SUBJECTS = 100_000
MAX_WORKERS = 256
MAX_SHEET_FRAMES = 1000       # frames on one contact sheet (preview --frames)
NETWORK_STRIDE, NETWORK_MIN_SIDE = 32, 64     # train/networks.py: sizes the networks take


def _int_range(flag: str, value: int | None, lo: int, hi: int) -> None:
    if value is not None and not lo <= value <= hi:
        raise EndosimError(f"{flag} must be an integer in [{lo}, {hi}], got {value}")


def _positive(flag: str, value: float | None, allow_zero: bool = False) -> None:
    if value is None:
        return
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        what = ">= 0" if allow_zero else "> 0"
        raise EndosimError(f"{flag} must be a finite number {what}, got {value}")


def _unit_interval(flag: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and 0 <= value <= 1):
        raise EndosimError(f"{flag} must be in [0, 1], got {value}")


def _path(flag: str, value: str | None) -> None:
    """An empty path would silently mean the current folder (or a default one)."""
    if value is not None and not str(value).strip():
        raise EndosimError(f"{flag} must not be empty")


def _paths(flag: str, values: list[str] | None) -> None:
    for v in values or []:
        _path(flag, v)


def _intrinsics(flag: str, K: tuple | None) -> None:
    if K is None:
        return
    if not all(math.isfinite(v) for v in K) or K[0] <= 0 or K[1] <= 0:
        raise EndosimError(f"{flag} needs finite fx, fy > 0 and finite cx, cy, got {','.join(map(str, K))}")


def check_device(flag: str, name: str | None) -> None:
    """auto, cpu, cuda or cuda:N, and a CUDA device only where torch sees one."""
    if name is None or name in ("auto", "cpu"):
        return
    m = re.fullmatch(r"cuda(?::(\d+))?", name)
    if not m:
        raise EndosimError(f"{flag} must be auto, cpu, cuda or cuda:N, got '{name}'")
    import torch   # only here: the check needs it, and only for a CUDA device
    if not torch.cuda.is_available():
        raise EndosimError(f"{flag} {name}: CUDA is not available on this machine "
                           f"(torch {torch.__version__}); use --device cpu")
    index, count = int(m.group(1) or 0), torch.cuda.device_count()
    if index >= count:
        raise EndosimError(f"{flag} {name}: this machine has {count} CUDA device(s), 0 to {count - 1}")


def _frames_memory(frames: int, what: str) -> None:
    resources.require_memory(frames * resources.BYTES_PER_FRAME, what)


def parse_channels(text: str | None) -> tuple[str, ...]:
    """``--channels normals,flow`` -> the channels in format order; EndosimError naming a bad
    value. An empty (default) value asks for none."""
    from endosim.format import CHANNELS   # light: numpy and Pillow
    names = [c.strip() for c in (text or "").split(",")]
    if not any(names):
        return ()
    for name in names:
        if name not in CHANNELS:
            what = "an empty name" if not name else f"unknown channel '{name}'"
            raise EndosimError(f"--channels {text}: {what}; choose from {', '.join(CHANNELS)} (comma-separated)")
    return tuple(c for c in CHANNELS if c in names)


def _render(a) -> None:
    parse_channels(a.channels)
    _int_range("--n", a.n, 1, MAX_FRAMES)
    _int_range("--seed", a.seed, 0, MAX_SEED)
    _path("--out", a.out)
    _path("--scene", a.scene)
    _int_range("--spp", a.spp, 1, 2 ** 62)      # the scene check then bounds it by memory
    _frames_memory(a.n, f"--n {a.n}")
    if a.out:
        outputs.refuse_unusable(a.out, [])


def _dataset(a) -> None:
    _render(a)
    _int_range("--subjects", a.subjects, 1, MAX_SUBJECTS)
    _int_range("--workers", a.workers, 1, MAX_WORKERS)
    if a.seed + a.subjects > MAX_SEED:
        raise EndosimError(f"--seed {a.seed} + --subjects {a.subjects} exceeds the largest seed {MAX_SEED}")
    from endosim import format as fmt      # light: numpy and Pillow
    if fmt.is_sequence(a.out) or fmt.is_incomplete(a.out):
        raise EndosimError(f"--out {a.out} holds a sequence, not a dataset: subject folders written "
                           "inside it would hide in it; choose another --out")


# `train --weight NAME=VALUE`: the loss constants (train.losses.LossWeights, whose fields these
# are; tests/test_robustness.py checks that they agree) and the range each takes. alpha mixes
# SSIM and L1 (eq. 1); the others scale a term, and a negative one would reward that term's error.
MAX_WEIGHT = 1e6
WEIGHT_RULES = {
    "alpha": (lambda v: 0 <= v <= 1, "in [0, 1] (the SSIM share of the photometric error)"),
    **{name: (lambda v: 0 <= v <= MAX_WEIGHT, f"in [0, {MAX_WEIGHT:g}]")
       for name in ("smoothness", "gamma", "psi", "zeta", "theta")},
}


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


def _folders(flag: str, values: list[str] | None) -> None:
    """Folders that must exist (a missing one would fail only after the work it is for)."""
    _paths(flag, values)
    for v in values or []:
        if not Path(v).is_dir():
            raise EndosimError(f"{flag} {v}: no such folder")


def _train(a) -> None:
    parse_weights(a.weight)
    _paths("--data", a.data)
    _folders("--val", a.val)
    _int_range("--val-every", a.val_every, 1, 10 ** 9)
    if a.val_every is not None and not a.val and not a.resume:
        raise EndosimError(f"--val-every {a.val_every} needs --val (the folders to score)")
    _path("--out", a.out)
    _int_range("--epochs", a.epochs, 1, 100_000)
    _int_range("--steps-per-epoch", a.steps_per_epoch, 0, 10 ** 9)
    _int_range("--batch-size", a.batch_size, 1, 65536)
    _positive("--lr", a.lr)
    _int_range("--stride", a.stride, 1, 10_000)
    _int_range("--seed", a.seed, 0, MAX_SEED)
    _path("--pretrained", a.pretrained)
    if a.size:
        batch = a.batch_size or 1
        resources.require_memory(batch * a.size[0] * a.size[1] * resources.BYTES_PER_TRAIN_PIXEL,
                                 f"training at --size {a.size[0]}x{a.size[1]} with batch {batch}")
    check_device("--device", a.device)
    outputs.refuse_unusable(a.out, [*a.data, *(a.val or []), a.pretrained])
    if Path(a.out).exists() and not Path(a.out).is_dir():
        raise EndosimError(f"--out {a.out}: exists and is not a folder; --out names the run folder")


def _eval(a) -> None:
    _path("--ckpt", a.ckpt)
    if not 0 < a.half_fov_deg < 180:
        raise EndosimError(f"--half-fov-deg must be in (0, 180) degrees, got {a.half_fov_deg:g}")
    _paths("--data", a.data)
    _path("--out", a.out)
    return outputs.claim_folder(a.out, a.overwrite, command="eval", inputs=[a.ckpt, *a.data])


def _ablate(a) -> None:
    _path("--out", a.out)
    outputs.refuse_unusable(a.out, [*(a.train or []), *(a.test or []), *(a.val or [])])
    if a.val and not a.train:
        raise EndosimError("--val needs --train (without it, the paper's split renders its own validation subject)")
    _folders("--val", a.val)
    _int_range("--seed", a.seed, 0, MAX_SEED)
    _int_range("--seeds", a.seeds, 1, 1000)
    if a.seed + a.seeds > MAX_SEED:
        raise EndosimError(f"--seed {a.seed} + --seeds {a.seeds} exceeds the largest seed {MAX_SEED}")
    _paths("--train", a.train)
    _paths("--test", a.test)     # --methods: endosim.cli parses it first (train.methods)


def _vo(a) -> None:
    _paths("--data", a.data)
    _path("--out", a.out)
    return outputs.claim_folder(a.out, a.overwrite, command="vo", inputs=a.data)


def network_size(flag: str, size: tuple[int, int] | None) -> None:
    """A size the depth and pose networks take: divisible by 32 (the encoder's five halvings)
    and at least 64 per side (their decoders' reflection padding needs 2 pixels at 1/32)."""
    if size is None:
        return
    w, h = size
    if w % NETWORK_STRIDE or h % NETWORK_STRIDE or min(w, h) < NETWORK_MIN_SIDE:
        raise EndosimError(f"{flag} {w}x{h}: the networks take sizes divisible by {NETWORK_STRIDE} and at least "
                           f"{NETWORK_MIN_SIDE}x{NETWORK_MIN_SIDE} (e.g. 64x64, 96x64, 288x256)")


def _predict(a) -> None:
    _path("--ckpt", a.ckpt)
    _path("--input", a.input)
    _path("--out", a.out)
    _intrinsics("--K", a.K)
    _int_range("--batch", a.batch, 1, 65536)
    _int_range("--every", a.every, 1, 10 ** 9)
    _positive("--fps", a.fps)
    network_size("--size", a.size)
    if a.size:
        resources.require_memory(a.batch * a.size[0] * a.size[1] * resources.BYTES_PER_PREDICT_PIXEL,
                                 f"predict at --size {a.size[0]}x{a.size[1]} with --batch {a.batch}")
    check_device("--device", a.device)
    outputs.refuse_unusable(a.out, [a.input, a.ckpt])


def _fuse(a) -> None:
    _path("--data", a.data)
    _path("--out", a.out)
    _positive("--voxel-mm", a.voxel_mm)
    _positive("--trunc-mm", a.trunc_mm)
    check_device("--device", a.device)
    return outputs.claim_folder(a.out, a.overwrite, command="fuse", inputs=[a.data, a.reference])


def _preview(a) -> None:
    _path("path", a.path)
    _path("-o", a.output)
    claim = outputs.claim_file(a.output, a.overwrite, command="preview", inputs=[a.path])
    if Path(a.output).suffix.lower() != ".png":
        raise EndosimError(f"-o {a.output}: the contact sheet is a PNG; give a name ending in .png")
    _int_range("--frames", a.frames, 1, MAX_SHEET_FRAMES)
    return claim


def _reference(a) -> None:
    _path("--out", a.out)
    outputs.refuse_unusable(a.out, [a.colmap, a.mesh, a.images])
    _positive("--scale", a.scale)
    _positive("--fps", a.fps)
    _unit_interval("--balance", a.balance)


def _export_colmap(a) -> None:
    _path("path", a.path)
    _path("--out", a.out)
    return outputs.claim_folder(a.out, a.overwrite, command="export-colmap", inputs=[a.path])


def _import(a) -> None:
    if a.dataset == "colmap":          # `import colmap` is the former `reference` verb
        return _reference(a)
    _path("SRC", a.src)
    _path("--out", a.out)
    _positive("--fps", a.fps)
    _intrinsics("--K", getattr(a, "K", None))
    _intrinsics("--intrinsics", getattr(a, "intrinsics", None))
    outputs.refuse_unusable(a.out, [a.src])


def _compare(a) -> None:
    _path("A", a.a)
    _path("B", a.b)
    if a.names is not None and (len(a.names.split(",")) != 2 or not all(n.strip() for n in a.names.split(","))):
        raise EndosimError(f"--names: expected two names, A,B, got {a.names!r}")
    if a.figure is not None:
        _path("--figure", a.figure)
        claim = outputs.claim_file(a.figure, a.overwrite, "--figure", command="compare", inputs=[a.a, a.b])
        if Path(a.figure).suffix.lower() != ".png":
            raise EndosimError(f"--figure {a.figure}: the figure is a PNG; give a name ending in .png")
        return claim


def _check(a) -> None:
    _path("SEQ", a.path)
    if a.out is not None:
        _path("--out", a.out)
    else:     # the default report folder, in the current one (decided here: it is claimed here)
        a.out = f"check_{Path(a.path).resolve().name}"
    return outputs.claim_folder(a.out, a.overwrite, command="check", inputs=[a.path])


def _info(a) -> None:
    _path("path", a.path)        # "" would read the current folder


_CHECKS = {"info": _info, "render": _render, "dataset": _dataset, "train": _train, "eval": _eval, "ablate": _ablate,
           "vo": _vo, "predict": _predict, "fuse": _fuse, "preview": _preview, "reference": _reference,
           "export-colmap": _export_colmap, "import": _import, "check": _check, "compare": _compare}


def check_arguments(args: argparse.Namespace) -> list[outputs.Claim]:
    """Raise EndosimError at the first value of the parsed command line outside its range; the
    command's claimed outputs (`endosim.outputs.Claim`) otherwise, to enter around its work."""
    check = _CHECKS.get(args.command)
    claim = check(args) if check else None
    return [claim] if claim is not None else []


def _value_options(parser: argparse.ArgumentParser) -> set[str]:
    """Option strings (of the parser and every subparser) that take a value."""
    found = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                found |= _value_options(sub)
        elif action.option_strings and action.nargs != 0:
            found.update(action.option_strings)
    return found


def join_negative_values(argv: list[str], parser: argparse.ArgumentParser) -> list[str]:
    """['--size', '-64x48'] -> ['--size=-64x48'] for options that take a value, so a value that
    starts with '-' and a digit reaches the option's own check instead of argparse's
    "expected one argument"."""
    options = _value_options(parser)
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok in options and i + 1 < len(argv) and re.match(r"-[\d.]", argv[i + 1]):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out
