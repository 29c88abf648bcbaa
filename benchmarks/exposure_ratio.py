"""Brightness constancy of rendered sequences: percentiles of the exposure ratio e_t / e_{t+s}.

For every folder given (a sequence, or a dataset of subject_* sequences, pooled) prints the
5th, 50th and 95th percentile of the ratio of meta.json's "exposures" between frames `s`
apart (issue 29 item 3's target: stride 14 between 0.8 and 1.25), and the look statistics of
its frames (benchmarks/look_stats.py; targets: highlights 0.1-2 %, luminance p95 0.6-0.85).

A folder rendered with `exposure_time_constant = 0` holds the metered exposures themselves
(each frame's own metering), so `--time-constants` also prints the ratios the auto-exposure
loop (sim.generate.auto_exposure) would give them at other time constants, without rendering
(what the time constant was chosen with; the frames' look statistics are then those of the
render, so they are left blank).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/exposure_ratio.py FOLDER... [--strides 4 14]
        [--time-constants 0.5 1 2] [--no-look]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from endosim import format as fmt  # noqa: E402
from sim.generate import auto_exposure  # noqa: E402

TARGET = (0.8, 1.25)     # stride-14 ratio, 5th-95th percentile


def sequences(folder: Path) -> list[Path]:
    """The folder itself when it is a sequence, else its subject_* sequences."""
    if (folder / fmt.META_FILE).is_file():
        return [folder]
    subjects = sorted(p for p in folder.glob("subject_*") if (p / fmt.META_FILE).is_file())
    if not subjects:
        sys.exit(f"{folder}: neither a sequence nor a dataset of subject_* sequences")
    return subjects


def time_constant(meta: dict) -> float:
    """The render's exposure_time_constant (0 for folders rendered before the key)."""
    return float(meta["source"]["config"]["render"].get("exposure_time_constant", 0.0))


def ratios(exposures: np.ndarray, stride: int) -> np.ndarray:
    """e_t / e_{t+stride} for every t with both frames in the sequence."""
    return exposures[:-stride] / exposures[stride:]


def percentiles(per_sequence: list[np.ndarray], stride: int) -> tuple[float, float, float]:
    r = np.concatenate([ratios(e, stride) for e in per_sequence])
    return tuple(float(v) for v in np.percentile(r, [5, 50, 95]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--strides", nargs="+", type=int, default=[4, 14])
    ap.add_argument("--time-constants", nargs="*", type=float, default=[],
                    help="also the loop at these time constants (s), from a render at 0")
    ap.add_argument("--no-look", action="store_true", help="leave out the look statistics")
    args = ap.parse_args()
    cols = " | ".join(f"stride {s}: p5 / p50 / p95" for s in args.strides)
    print(f"| data | time constant (s) | {cols} | highlight fraction | luminance p95 |")
    print("|---|---|" + "---|" * len(args.strides) + "---|---|")
    for folder in args.folders:
        seqs = sequences(folder)
        metas = [fmt.read_meta(p) for p in seqs]
        applied = [fmt.frame_exposures(m) for m in metas]
        taus = {time_constant(m) for m in metas}
        tau = taus.pop() if len(taus) == 1 else float("nan")
        look = "| |"
        if not args.no_look:
            from look_stats import sequence_stats
            stats = [sequence_stats(p) for p in seqs]
            n = [len(e) for e in applied]       # pooled over frames: weighted by each one's count
            hi = np.average([s["highlight"] for s in stats], weights=n)
            p95 = np.average([s["p95"] for s in stats], weights=n)
            look = f"| {100 * hi:.2f} % | {p95:.2f} |"
        name = f"{folder.name} ({len(seqs)} x {len(applied[0])} frames)"
        rows = [(f"{tau:g} (rendered)", applied, look)]
        if args.time_constants and tau != 0:
            print(f"{folder}: rendered at time constant {tau:g}, not 0: its exposures are not the "
                  "metered ones, so --time-constants is skipped", file=sys.stderr)
        elif args.time_constants:
            for t in args.time_constants:
                fps = [float(m["fps"]) for m in metas]
                rows.append((f"{t:g} (from the metering)",
                             [np.asarray(auto_exposure(e.tolist(), f, t)) for e, f in zip(applied, fps)],
                             "| | |"))
        for label, exposures, tail in rows:
            cells = " | ".join("{:.2f} / {:.2f} / {:.2f}".format(*percentiles(exposures, s))
                               for s in args.strides)
            print(f"| {name} | {label} | {cells} {tail}")


if __name__ == "__main__":
    main()
