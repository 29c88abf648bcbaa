"""A sweep's section of ablation.md and its figure (OUT/sweep.png): each metric of every row
against the swept value, with the 95 % interval the verdicts use (train.bootstrap: seeds and
150-frame blocks resampled), here of one row's pooled metric rather than of a difference."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from train.bootstrap import bootstrap_one
from train.pooling import blocks, has_blocks
from train.sweep import Sweep
from train.verdicts import UNSEEN as UNSEEN_POOL, Claim, judge_claim, verdict, verdict_lines

__all__ = ["sweep_points", "sweep_section", "sweep_verdicts", "sweep_figure"]

SWEEP_PNG = "sweep.png"
UNSEEN, TRAIN = "unseen", "train"
# (metric, what the table and figure call it)
METRICS = (("a1", "depth a1"), ("rpe_rot_mean", "frame-to-frame rotation error (°)"),
           ("rot_mean", "rotation APE (°)"))
# what the sweep's verdicts judge, on unseen data: (metric, its name, whether higher is better)
JUDGED = (("a1", "depth a1", True), ("rpe_rot_mean", "frame-to-frame rotation error (rpe_rot_mean)", False))


def sweep_points(learned: dict[str, list[dict[str, list[dict]]]], sweep: Sweep, bases: dict[str, str],
                 train_label: str) -> list[dict]:
    """One record per (row, pool, metric) that every seed of the row evaluated: the row, the
    row it varies (`base`), the value (None for a row the sweep leaves as it is), the pooled
    metric over the seeds and its 95 % bootstrap interval. Pools: `unseen` (every test set
    but the training data, pooled) and `train` (the training data)."""
    out = []
    for label, per_seed in learned.items():
        k = next((i for i in range(len(sweep.values)) if sweep.label(bases[label], i) == label), None)
        sets = {UNSEEN: [s for s in per_seed[0] if s != train_label], TRAIN: [train_label]}
        for pool, labels in sets.items():
            for metric, what in METRICS:
                entries = [[e for s in labels for e in seed[s]] for seed in per_seed]
                if not labels or not all(es and has_blocks(es, metric) for es in entries):
                    continue
                nd = [blocks(es, metric) for es in entries]
                est, lo, hi = bootstrap_one(np.stack([n for n, _ in nd]), np.stack([d for _, d in nd]))
                out.append({"row": label, "base": bases[label], "value": None if k is None else sweep.values[k],
                            "text": None if k is None else sweep.texts[k], "pool": pool, "metric": metric,
                            "what": what, "seeds": len(per_seed), "estimate": est, "low": lo, "high": hi})
    return out


def _cell(r: dict | None) -> str:
    if r is None:
        return "-"
    return f"{r['estimate']:.4f} [{r['low']:.4f}, {r['high']:.4f}]"


def sweep_section(learned: dict, sweep: Sweep, bases: dict[str, str], train_label: str, out: Path,
                  marks: dict[str, str], own: dict[str, bool] | None = None,
                  still_improving: set[str] = frozenset(), pose_at_identity: set[str] = frozenset()) -> list[str]:
    """The `## Sweep` lines of ablation.md, its table and verdicts (sweep_verdicts); draws
    out/sweep.png. own: row -> whether its value gives the varied row's own config (marked `*`)."""
    points = sweep_points(learned, sweep, bases, train_label)
    own = own or {}
    weights = ", ".join(sweep.weights())
    lines = [f"## Sweep of `{sweep.key}`", "",
             f"One row per value of `{sweep.key}`" + (f" (the loss weights {weights})" if weights else "")
             + "; rows whose loss reads none of them stay as they are, as references (`-`). Each cell is the "
             "row's metric pooled over its seeds and the pool's pixels, frames or steps, with its 95 % "
             "bootstrap interval (seeds and 150-frame blocks resampled, as the verdicts). `*`: the value "
             "gives the row's own config (the paper's weights for a weight). "
             f"Drawn in [{SWEEP_PNG}]({SWEEP_PNG}).", "",
             f"| row | {sweep.key} | test data | " + " | ".join(w for _, w in METRICS) + " | training |",
             "|---|---|---|" + "---|" * len(METRICS) + "---|"]
    for label in learned:
        for pool in (UNSEEN, TRAIN):
            found = {r["metric"]: r for r in points if r["row"] == label and r["pool"] == pool}
            if not found:
                continue
            first = next(iter(found.values()))
            value = "-" if first["text"] is None else first["text"] + (" *" if own.get(label) else "")
            lines.append(f"| {first['base']} | {value} | {pool} | "
                         + " | ".join(_cell(found.get(m)) for m, _ in METRICS) + f" | {marks.get(label, '-')} |")
    if points:
        sweep_figure(points, sweep, out / SWEEP_PNG, own)
    return lines + [""] + sweep_verdicts(learned, sweep, bases, train_label, points, own,
                                         still_improving, pose_at_identity)


def _better(a: str, b: str, higher: bool) -> tuple:
    """The difference that is > 0 when row a beats row b on unseen data."""
    return ((1, a, UNSEEN_POOL), (-1, b, UNSEEN_POOL)) if higher else ((1, b, UNSEEN_POOL), (-1, a, UNSEEN_POOL))


def sweep_verdicts(learned: dict, sweep: Sweep, bases: dict[str, str], train_label: str, points: list[dict],
                   own: dict[str, bool], still_improving: set[str] = frozenset(),
                   pose_at_identity: set[str] = frozenset()) -> list[str]:
    """The questions a sweep of a row's weights answers (the paper's premise that direct's weights
    are hard to find), per swept row and judged metric, on unseen data:
    - does the row at its best value beat each row the sweep leaves as it is?
    - how far is its own setting (the paper's weights) from its best?
    - which values are within the best's interval (its lead over them not resolved): the band."""
    swept = list(dict.fromkeys(bases[r] for r in learned if bases[r] != r))
    if not swept:
        return []
    references = [r for r in learned if bases[r] == r]
    lines = ["### Verdicts of the sweep", "",
             "On unseen data, with the verdicts' paired bootstrap. The best value is the one with the best "
             "point estimate on the same data, so its lead is flattered (the winner of several): read its "
             "claims with the band, whose width is the finding when the intervals are wide.", ""]
    for base in swept:
        rows = [r for r in learned if bases[r] == base]
        text = {r["row"]: r["text"] for r in points if r["row"] in rows}
        for metric, what, higher in JUDGED:
            est = {r["row"]: r["estimate"] for r in points
                   if r["row"] in rows and r["pool"] == UNSEEN and r["metric"] == metric}
            if len(est) < 2:
                lines.append(f"- {base}, {what}: skipped, fewer than two values evaluated on unseen data.")
                continue
            best = (max if higher else min)(est, key=est.get)
            name = f"{base} at its best `{sweep.key}={text[best]}`"
            claims = [Claim(f"{name} beats {ref} on unseen data in {what}", metric, (_better(best, ref, higher),))
                      for ref in references]
            paper = next((r for r in rows if own.get(r)), None)
            if paper is not None and paper != best:
                claims.append(Claim(f"{name} beats its own setting `{sweep.key}={text[paper]}` on unseen data "
                                    f"in {what} (how far the paper's weights are from the best)", metric,
                                    (_better(best, paper, higher),)))
            lines += verdict_lines(learned, train_label, claims, still_improving, pose_at_identity)
            if paper == best:
                lines.append(f"- {base}'s own setting `{sweep.key}={text[paper]}` is its best in {what} "
                             "by the point estimate.")
            lines.append(_band_line(learned, train_label, sweep, base, rows, best, text, metric, what, higher))
    return lines + [""]


def _band_line(learned, train_label, sweep: Sweep, base: str, rows: list[str], best: str, text: dict,
               metric: str, what: str, higher: bool) -> str:
    """The values whose difference from the best has an interval that does not exclude 0."""
    within = []
    for r in rows:
        if r == best:
            within.append(r)
            continue
        j = judge_claim(learned, train_label, Claim("", metric, (_better(best, r, higher),)))
        if not j.skipped and verdict(list(j.intervals)) != "holds":
            within.append(r)
    values = [sweep.values[sweep.texts.index(text[r])] for r in within if text.get(r) is not None]
    numbers = [float(v) for v in values if not isinstance(v, str)]
    span = (f", a span of {max(numbers) / min(numbers):.3g}x" if len(numbers) > 1 and min(numbers) > 0 else "")
    return (f"- {base}'s band in {what}: {len(within)} of {len(rows)} values within the best's interval "
            f"(`{'`, `'.join(text[r] for r in within)}`){span}.")


def _positions(sweep: Sweep) -> tuple[list[float], bool]:
    """x of each value and whether the axis is logarithmic (positive numbers spanning 10x or
    more); words (light, channels) sit at 0, 1, 2 ..."""
    if any(isinstance(v, str) for v in sweep.values):
        return list(range(len(sweep.values))), False
    xs = [float(v) for v in sweep.values]
    return xs, min(xs) > 0 and max(xs) / min(xs) >= 10


def sweep_figure(points: list[dict], sweep: Sweep, png: Path, own: dict[str, bool] | None = None) -> None:
    """A panel per (pool, metric): every swept row's metric against the value, with its 95 %
    interval, a dotted vertical line at the value that is the row's own config (own: row ->
    whether it is); a row the sweep leaves as it is as a line with its interval as a band."""
    own = own or {}
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from endosim.atomic import atomic_path
    pools = [p for p in (UNSEEN, TRAIN) if any(r["pool"] == p for r in points)]
    metrics = [(m, w) for m, w in METRICS if any(r["metric"] == m for r in points)]
    xs, log = _positions(sweep)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    bases = list(dict.fromkeys(r["base"] for r in points))
    fig, axes = plt.subplots(len(pools), len(metrics), figsize=(max(3.6 * len(metrics), 6.0), 2.9 * len(pools)),
                             squeeze=False)
    for i, pool in enumerate(pools):
        for j, (metric, what) in enumerate(metrics):
            ax = axes[i][j]
            for n, base in enumerate(bases):
                rs = [r for r in points if r["base"] == base and r["pool"] == pool and r["metric"] == metric]
                c = colours[n % len(colours)]
                swept = [r for r in rs if r["value"] is not None]
                if swept:
                    x = [xs[sweep.texts.index(r["text"])] for r in swept]
                    y = np.array([r["estimate"] for r in swept])
                    err = np.array([[r["estimate"] - r["low"] for r in swept],
                                    [r["high"] - r["estimate"] for r in swept]])
                    ax.errorbar(x, y, yerr=np.nan_to_num(err), fmt="o-", color=c, capsize=2, ms=4, lw=1, label=base)
                    for r in (r for r in swept if own.get(r["row"])):
                        ax.axvline(xs[sweep.texts.index(r["text"])], color=c, ls=":", lw=0.9,
                                   label=f"{base}'s own setting")
                for r in (r for r in rs if r["value"] is None):
                    ax.axhline(r["estimate"], color=c, ls="--", lw=1, label=f"{base} (not swept)")
                    if math.isfinite(r["low"]) and math.isfinite(r["high"]):
                        ax.axhspan(r["low"], r["high"], color=c, alpha=0.15, lw=0)
            if log:
                ax.set_xscale("log")
            if any(isinstance(v, str) for v in sweep.values):
                ax.set_xticks(xs, sweep.texts)
            ax.set_xlabel(sweep.key, fontsize=8)
            ax.set_title(f"{what}, {pool}", fontsize=8)
            ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=6)
    fig.suptitle(f"sweep of {sweep.key}: pooled over seeds, 95 % bootstrap interval", fontsize=9)
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
