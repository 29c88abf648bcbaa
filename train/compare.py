"""Two ablations side by side: does a change of the data (a look, a lens, a dataset version) or
of the code change each method's result?

Both folders are `endosim ablate` outputs (or their kept evaluations, scripts/keep_results.sh)
on the same test sets: the same sequences' geometry, so that their 150-frame blocks pair. For
every learned row that both have, and each metric, the difference B - A (oriented so that > 0
means B is better: a1 higher, rotation error lower) gets a paired bootstrap interval
(train.bootstrap): the seeds both ran, resampled in pairs by seed index, and the blocks
resampled alike for both. Verdict: `B better`, `B worse` (the interval excludes 0) or
`no difference resolved`.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from endosim import EndosimError
from train.ablate import slug
from train.bootstrap import bootstrap
from train.methods import VARIANTS
from train.pooling import blocks, has_blocks

UNSEEN, TRAIN = "unseen", "train"
# (metric, pool, +1 if higher is better else -1, what it is)
COMPARED = (("a1", UNSEEN, 1, "depth a1, unseen subjects"),
            ("a1", TRAIN, 1, "depth a1, training subjects"),
            ("rpe_rot_mean", UNSEEN, -1, "frame-to-frame rotation error (degrees), unseen subjects"),
            ("rot_mean", UNSEEN, -1, "rotation APE (rot_mean), unseen subjects"))


def read_ablation(folder: str | Path) -> dict[str, dict[int, dict[str, list[dict]]]]:
    """{row: {seed: {test set folder name: per-sequence entries}}} of an ablation's
    eval/<row>/seed_<k>/<set>/metrics.json (learned rows only; the baselines learn nothing)."""
    root = Path(folder) / "eval"
    if not root.is_dir():
        raise EndosimError(f"{folder}: no eval/ folder (not an `endosim ablate` output)")
    rows = {}
    for label in VARIANTS:
        seeds = {}
        for seed_dir in sorted((root / slug(label)).glob("seed_*")):
            sets = {m.parent.name: list(json.loads(m.read_text())["sequences"].values())
                    for m in sorted(seed_dir.glob("*/metrics.json"))}
            if sets and re.fullmatch(r"seed_\d+", seed_dir.name):
                seeds[int(seed_dir.name[5:])] = sets
        if seeds:
            rows[label] = seeds
    if not rows:
        raise EndosimError(f"{folder}: eval/ holds no evaluated row ({', '.join(VARIANTS)})")
    return rows


# the folder of ablate's training-data row: "train (3-6)" or "train (N sequences)"
TRAIN_SET = re.compile(r"train_(3-6|\d+_sequences?)")


def _pools(sets: list[str]) -> dict[str, list[str]]:
    train = [s for s in sets if TRAIN_SET.fullmatch(s)]
    return {TRAIN: train, UNSEEN: [s for s in sets if s not in train]}


def compare(a: dict, b: dict, metrics=COMPARED) -> list[dict]:
    """One record per (row both have, metric): the seeds both evaluated, each side's pooled value
    (pooled over those seeds), and the oriented difference with its 95 % interval and verdict."""
    out = []
    for row in (r for r in VARIANTS if r in a and r in b):
        seeds = sorted(set(a[row]) & set(b[row]))
        if not seeds:
            continue
        sets = sorted(set.intersection(*(set(side[row][k]) for side in (a, b) for k in seeds)))
        pools = _pools(sets)
        for metric, pool_name, sign, what in metrics:
            labels = pools[pool_name]
            entries = {side: [[e for s in labels for e in d[row][k][s]] for k in seeds]
                       for side, d in (("A", a), ("B", b))}
            if not labels or not all(has_blocks(e, metric) for es in entries.values() for e in es):
                continue
            cells = {}
            for side, per_seed in entries.items():
                nd = [blocks(e, metric) for e in per_seed]
                cells[side] = (np.stack([n for n, _ in nd]), np.stack([d for _, d in nd]))
            if cells["A"][0].shape != cells["B"][0].shape:
                raise EndosimError(f"{row}, {pool_name}: the two ablations' test sets have different frames "
                                   f"({cells['A'][0].shape[1]} and {cells['B'][0].shape[1]} blocks); "
                                   "they must be the same sequences")
            est, lo, hi = bootstrap(cells, {"A": pool_name, "B": pool_name},
                                    lambda v, s=sign: s * (v["B"] - v["A"]))
            value = {side: float(n.sum() / d.sum()) for side, (n, d) in cells.items()}   # pooled over the seeds
            verdict = "B better" if lo > 0 else "B worse" if hi < 0 else "no difference resolved"
            out.append({"row": row, "metric": metric, "pool": pool_name, "what": what, "seeds": seeds,
                        "A": value["A"], "B": value["B"], "difference": est, "low": lo, "high": hi,
                        "verdict": verdict})
    return out


def compare_markdown(records: list[dict], name_a: str, name_b: str) -> str:
    """The comparison as a Markdown table, one line per row and metric."""
    if not records:
        return "No row and metric that both ablations evaluated.\n"
    lines = [f"A = {name_a}, B = {name_b}. Difference oriented so that > 0 means B is better (a1 higher, "
             "rotation error lower), with its 95 % paired bootstrap interval (seeds paired by index, "
             "150-frame blocks resampled alike).", "",
             "| row | metric | seeds | A | B | B better by | 95 % CI | verdict |",
             "|---|---|---|---|---|---|---|---|"]
    for r in records:
        seeds = ",".join(map(str, r["seeds"]))
        lines.append(f"| {r['row']} | {r['what']} | {seeds} | {r['A']:.4f} | {r['B']:.4f} | {r['difference']:+.4f} "
                     f"| [{r['low']:+.4f}, {r['high']:+.4f}] | {r['verdict']} |")
    return "\n".join(lines) + "\n"


def forest_plot(records: list[dict], name_a: str, name_b: str, png: str | Path) -> None:
    """One panel per metric: each row's difference B - A (oriented, > 0: B better) with its 95 %
    interval, coloured by verdict, beside the line of no difference."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from endosim.atomic import atomic_path
    panels = [(m, p, w) for m, p, _, w in COMPARED if any(r["metric"] == m and r["pool"] == p for r in records)]
    if not panels:
        raise EndosimError("no row and metric that both ablations evaluated: nothing to plot")
    rows = [r for r in VARIANTS if any(rec["row"] == r for rec in records)]
    colour = {"B better": "tab:green", "B worse": "tab:red", "no difference resolved": "0.4"}
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 0.45 * len(rows) + 1.4), squeeze=False)
    for ax, (metric, pool_name, what) in zip(axes[0], panels):
        for y, row in enumerate(rows):
            r = next((r for r in records if (r["row"], r["metric"], r["pool"]) == (row, metric, pool_name)), None)
            if r is not None:
                ax.errorbar(r["difference"], y, xerr=[[r["difference"] - r["low"]], [r["high"] - r["difference"]]],
                            fmt="o", color=colour[r["verdict"]], capsize=3)
        ax.axvline(0, color="k", lw=0.8)
        ax.set_yticks(range(len(rows)), rows if ax is axes[0][0] else [""] * len(rows))
        ax.set_ylim(len(rows) - 0.5, -0.5)
        ax.set_title(what.replace(", ", ",\n", 1), fontsize=8)
        ax.tick_params(labelsize=7)
    fig.suptitle(f"{name_b} against {name_a}: > 0 means {name_b} is better (95 % interval)", fontsize=9)
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
