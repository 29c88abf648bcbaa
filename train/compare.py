"""Two ablations side by side: does a change of the data (a look, a lens, a dataset version) or
of the code change each method's result?

Both folders are `endosim ablate` outputs (or their kept evaluations, scripts/keep_results.sh)
on the same test sets: the same sequences' geometry, so that their 150-frame blocks pair. For
every learned row that both have, and each metric, the difference B - A (oriented so that > 0
means B is better: a1 higher, rotation error lower) gets a paired bootstrap interval
(train.bootstrap): the seeds both ran, resampled in pairs by seed index, and the blocks
resampled alike for both. Verdict: `B better`, `B worse` (the interval excludes 0) or
`no difference resolved`.

A *contrast* of two rows X and Y (`--contrast X,Y`) asks whether X loses less than Y from A to
B: the difference of their oriented changes, X's (B - A) minus Y's, over the seeds all four
cells ran, bootstrapped in one draw (seeds paired by index across rows too, as ablate's
verdicts pair them). The claim "X loses less than Y" holds when its interval is above 0, is
reversed below, and is not resolved otherwise.

The contrast's verdict follows ablate's rule (train.verdicts.judged): a `holds` or `reversed` is
held `not resolved` where a seed of either row, in either ablation, was still improving
(train.convergence, read from the runs' kept val.csv), and for a pose metric where one's pose
network stayed at identity.

A *trend* over several ablations (a reference made worse step by step) gives each row's value
on the unseen test sets in every ablation, pooled over that ablation's own seeds, with its 95 %
interval (seeds and blocks resampled), for a table and a figure of the metric against the level.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from endosim import EndosimError
from train.ablate import slug
from train.baselines import IDENTITY_NAME
from train.bootstrap import bootstrap, bootstrap_one
from train.convergence import IMPROVING, Convergence, judge
from train.curves import VAL_CSV, read_curve_if_any
from train.methods import VARIANTS
from train.pooling import POSE_BLOCK_KEYS, blocks, has_blocks
from train.results import METRICS_FILE, VO_NAME, read_evaluation
from train.verdicts import verdict

__all__ = ["ROWS", "read_ablation", "read_convergence", "compare", "compare_markdown", "contrast", "contrast_markdown",
           "forest_plot", "trend", "trend_markdown", "trend_figure"]

UNSEEN, TRAIN = "unseen", "train"
# (metric, +1 if higher is better else -1, what it is)
METRICS = (("a1", 1, "depth a1"),
           ("rpe_rot_mean", -1, "frame-to-frame rotation error (degrees)"),
           ("rot_mean", -1, "rotation APE (rot_mean)"))
TREND_METRICS = METRICS[:2]            # what a trend follows: depth a1 and frame-to-frame rotation
ROWS = (*VARIANTS, VO_NAME)           # the rows compared, in this order
# the folder of ablate's training-data row: "train (3-6)" or "train (N sequences)"
TRAIN_SET = re.compile(r"train_(3-6|\d+_sequences?)")


def read_ablation(folder: str | Path, identity: bool = False) -> dict[str, dict[int, dict[str, list[dict]]]]:
    """{row: {seed: {test set folder name: per-sequence entries}}} of an ablation's
    eval/<row>/seed_<k>/<set>/metrics.json, and VO's eval/vo/<set>/metrics.json as the row
    VO_NAME with seed 0 (it learns nothing, so a change in it is the data's alone; the trivial
    baselines see no images and are left out, but for the identity pose with ``identity``: the
    line a trend's rotation is read against)."""
    root = Path(folder) / "eval"
    if not root.is_dir():
        raise EndosimError(f"{folder}: no eval/ folder (not an `endosim ablate` output)")
    rows = {}
    for label in VARIANTS:
        seeds = {k: sets for k, seed_dir in _seed_dirs(root / slug(label)) if (sets := _sets(seed_dir))}
        if seeds:
            rows[label] = seeds
    vo = _sets(root / "vo")
    if vo:
        rows[VO_NAME] = {0: vo}
    still = {m.parent.parent.name: read_evaluation(m).entries()
             for m in sorted((root / "baselines").glob(f"*/{slug(IDENTITY_NAME)}/{METRICS_FILE}"))} if identity else {}
    if still:
        rows[IDENTITY_NAME] = {0: still}
    if not rows:
        raise EndosimError(f"{folder}: eval/ holds no evaluated row ({', '.join(VARIANTS)})")
    return rows


def read_convergence(folder: str | Path) -> dict[str, dict[int, Convergence]]:
    """{row: {seed: the convergence of its run}} from an ablation's runs/<row>/seed_<k>/val.csv
    (train.convergence's rule, as ablate applies it); a run without a kept curve is absent."""
    out = {}
    for label in VARIANTS:
        runs = {k: judge(curve) for k, d in _seed_dirs(Path(folder) / "runs" / slug(label))
                if (curve := read_curve_if_any(d / VAL_CSV)) is not None}
        if runs:
            out[label] = runs
    return out


def _seed_dirs(folder: Path) -> list[tuple[int, Path]]:
    """(k, folder/seed_<k>) for each seed folder of a row, in name order."""
    return [(int(d.name[5:]), d) for d in sorted(folder.glob("seed_*")) if re.fullmatch(r"seed_\d+", d.name)]


def _sets(folder: Path) -> dict[str, list[dict]]:
    """{test set folder name: its per-sequence entries} of folder/<set>/metrics.json
    (train.results.read_evaluation)."""
    return {m.parent.name: read_evaluation(m).entries() for m in sorted(folder.glob(f"*/{METRICS_FILE}"))}


def _pools(sets: list[str]) -> dict[str, list[str]]:
    """{pool: its test sets}: each unseen set alone (when there are several), the unseen sets
    pooled, and ablate's training-data row."""
    train = [t for t in sets if TRAIN_SET.fullmatch(t)]
    unseen = [t for t in sets if t not in train]
    alone = {t: [t] for t in unseen} if len(unseen) > 1 else {}
    return {**alone, UNSEEN: unseen, TRAIN: train}


def _cells(sides: dict[str, dict], rows: tuple[str, ...], seeds: list[int], labels: list[str], metric: str,
           pool_name: str) -> dict | None:
    """{(side, row): (num, den) (seeds, blocks)} of every side's rows on one pool, or None where
    an entry lacks the metric's blocks; refuses sides of different strides or frames."""
    entries = {(side, row): [[e for t in labels for e in d[row][k][t]] for k in seeds]
               for side, d in sides.items() for row in rows}
    if not labels or not all(has_blocks(e, metric) for es in entries.values() for e in es):
        return None
    cells = {}
    for key, per_seed in entries.items():
        nd = [blocks(e, metric) for e in per_seed]
        cells[key] = (np.stack([n for n, _ in nd]), np.stack([d for _, d in nd]))
    for row in rows:
        if metric == "rpe_rot_mean":
            strides = {side: sorted({e["pose"].get("rpe_stride") for es in entries[side, row] for e in es},
                                    key=str) for side in sides}
            if len({tuple(v) for v in strides.values()}) > 1:
                raise EndosimError(f"{row}, {pool_name}: frame-to-frame steps of {strides['A']} frames "
                                   f"against {strides['B']}; compare ablations of one stride")
        shapes = [cells[side, row][0].shape[1] for side in sides]
        if len(set(shapes)) > 1:
            raise EndosimError(f"{row}, {pool_name}: the two ablations' test sets have different frames "
                               f"({shapes[0]} and {shapes[1]} blocks); they must be the same sequences")
    return cells


def _shared(a: dict, b: dict, rows: tuple[str, ...]) -> tuple[list[int], list[str]]:
    """The seeds every row ran in both ablations, and the test sets all of those evaluated."""
    seeds = sorted(set.intersection(*(set(side[row]) for side in (a, b) for row in rows)))
    if not seeds:
        return [], []
    return seeds, sorted(set.intersection(*(set(side[row][k]) for side in (a, b) for row in rows for k in seeds)))


def _pooled(cells: dict) -> dict:
    return {key: float(n.sum() / d.sum()) for key, (n, d) in cells.items()}    # over the seeds and blocks


def compare(a: dict, b: dict, metrics=METRICS) -> list[dict]:
    """One record per (row both have, metric, pool): the seeds both evaluated, each side's value
    pooled over them, and the oriented difference with its 95 % interval and verdict. Pools:
    :func:`_pools` of the test sets both have."""
    out = []
    for row in (r for r in ROWS if r in a and r in b):
        seeds, sets = _shared(a, b, (row,))
        for metric, sign, what in metrics if seeds else ():
            for pool_name, labels in _pools(sets).items():
                cells = _cells({"A": a, "B": b}, (row,), seeds, labels, metric, pool_name)
                if cells is None:
                    continue
                est, lo, hi = bootstrap(cells, dict.fromkeys(cells, pool_name),
                                        lambda v, s=sign: s * (v["B", row] - v["A", row]))
                value = _pooled(cells)
                outcome = "B better" if lo > 0 else "B worse" if hi < 0 else "no difference resolved"
                out.append({"row": row, "metric": metric, "pool": pool_name, "what": what, "seeds": seeds,
                            "A": value["A", row], "B": value["B", row], "difference": est, "low": lo, "high": hi,
                            "verdict": outcome})
    return out


def contrast(a: dict, b: dict, x: str, y: str, metrics=METRICS, runs: dict[str, dict] | None = None) -> list[dict]:
    """One record per (metric, pool) for the claim "x loses less than y from A to B": each row's
    oriented change B - A, the contrast (x's minus y's) with its 95 % interval, and the verdict
    (holds, reversed or not resolved). Refuses a row that either ablation lacks.
    runs: {name of A, name of B: read_convergence of each}, which holds a verdict open (module
    docstring); None judges by the intervals alone."""
    for row in (x, y):
        for name, side in (("A", a), ("B", b)):
            if row not in side:
                raise EndosimError(f"--contrast: ablation {name} has no {row} row (it has {', '.join(side) or 'none'})")
    seeds, sets = _shared(a, b, (x, y))
    improving, at_identity = _open_rows(runs or {}, (x, y), seeds)
    out = []
    for metric, sign, what in metrics if seeds else ():
        for pool_name, labels in _pools(sets).items():
            cells = _cells({"A": a, "B": b}, (x, y), seeds, labels, metric, pool_name)
            if cells is None:
                continue
            est, lo, hi = bootstrap(cells, dict.fromkeys(cells, pool_name),
                                    lambda v, s=sign: s * ((v["B", x] - v["A", x]) - (v["B", y] - v["A", y])))
            value = _pooled(cells)
            out.append({"x": x, "y": y, "metric": metric, "pool": pool_name, "what": what, "seeds": seeds,
                        "change_x": sign * (value["B", x] - value["A", x]),
                        "change_y": sign * (value["B", y] - value["A", y]),
                        "contrast": est, "low": lo, "high": hi,
                        "verdict": _held(verdict([(lo, hi)]), improving,
                                         at_identity if metric in POSE_BLOCK_KEYS else [])})
    return out


def _held(by_intervals: str, improving: list[str], at_identity: list[str]) -> str:
    """The verdict, or where the interval decides it and a run holds it open, `the intervals
    alone: ...; not resolved (...)` (ablate's form, train.verdicts.judged, with the rows grouped)."""
    reasons = [f"still improving: {', '.join(improving)}"] * bool(improving) + \
              [f"pose at identity: {', '.join(at_identity)}"] * bool(at_identity)
    if by_intervals == "not resolved" or not reasons:
        return by_intervals
    return f"the intervals alone: {by_intervals}; not resolved ({'; '.join(reasons)})"


def _open_rows(runs: dict[str, dict], rows: tuple[str, ...], seeds: list[int]) -> tuple[list[str], list[str]]:
    """The rows, as `row in NAME`, that some of the seeds ran still improving, and those whose
    pose stayed at identity."""
    def which(test) -> list[str]:
        return [f"{row} in {name}" for name, conv in runs.items() for row in rows
                if any(test(c) for k, c in conv.get(row, {}).items() if k in seeds)]
    return which(lambda c: c.status == IMPROVING), which(lambda c: c.pose_at_identity)


def contrast_markdown(records: list[dict], name_a: str, name_b: str) -> str:
    """The contrast as a Markdown table, one line per metric and pool."""
    if not records:
        return "No metric that both rows of both ablations evaluated.\n"
    x, y = records[0]["x"], records[0]["y"]
    lines = [f"Claim: \"{x} loses less than {y} from {name_a} to {name_b}\". Each row's change {name_b} - "
             f"{name_a} is oriented (> 0: better in {name_b}); the contrast is {x}'s change minus {y}'s, with "
             "its 95 % paired bootstrap interval (seeds paired by index across both rows and ablations, "
             "150-frame blocks resampled alike).", "",
             f"| metric | test data | seeds | {x} change | {y} change | contrast | 95 % CI | verdict |",
             "|---|---|---|---|---|---|---|---|"]
    for r in records:
        lines.append(f"| {r['what']} | {r['pool']} | {','.join(map(str, r['seeds']))} | {r['change_x']:+.4f} "
                     f"| {r['change_y']:+.4f} | {r['contrast']:+.4f} | [{r['low']:+.4f}, {r['high']:+.4f}] "
                     f"| {r['verdict']} |")
    return "\n".join(lines) + "\n"


def compare_markdown(records: list[dict], name_a: str, name_b: str) -> str:
    """The comparison as a Markdown table, one line per row and metric."""
    if not records:
        return "No row and metric that both ablations evaluated.\n"
    lines = [f"A = {name_a}, B = {name_b}. Difference oriented so that > 0 means B is better (a1 higher, "
             "rotation error lower), with its 95 % paired bootstrap interval (seeds paired by index, "
             "150-frame blocks resampled alike).", "",
             "| row | metric | test data | seeds | A | B | B better by | 95 % CI | verdict |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        seeds = ",".join(map(str, r["seeds"]))
        lines.append(f"| {r['row']} | {r['what']} | {r['pool']} | {seeds} | {r['A']:.4f} | {r['B']:.4f} "
                     f"| {r['difference']:+.4f} | [{r['low']:+.4f}, {r['high']:+.4f}] | {r['verdict']} |")
    return "\n".join(lines) + "\n"


def forest_plot(records: list[dict], name_a: str, name_b: str, png: str | Path) -> None:
    """A panel per metric, a line per row: each pool's difference B - A (oriented, > 0: B
    better) with its 95 % interval, a marker per pool, coloured by verdict, beside the line of
    no difference."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from endosim.atomic import atomic_path
    if not records:
        raise EndosimError("no row and metric that both ablations evaluated: nothing to plot")
    panels = [(m, w) for m, _, w in METRICS if any(r["metric"] == m for r in records)]
    rows = [r for r in ROWS if any(rec["row"] == r for rec in records)]
    pools = list(dict.fromkeys(r["pool"] for r in records))
    markers = dict(zip(pools, "^vDpho"[:len(pools) - 2] + "os")) if len(pools) > 2 else dict(zip(pools, "os"))
    offset = {p: 0.5 * (k - (len(pools) - 1) / 2) / len(pools) for k, p in enumerate(pools)}
    colour = {"B better": "tab:green", "B worse": "tab:red", "no difference resolved": "0.45"}
    fig, axes = plt.subplots(1, len(panels), figsize=(3.4 * len(panels), 0.5 * len(rows) + 1.8), squeeze=False)
    for ax, (metric, what) in zip(axes[0], panels):
        for r in (r for r in records if r["metric"] == metric):
            y = rows.index(r["row"]) + offset[r["pool"]]
            ax.errorbar(r["difference"], y, xerr=[[r["difference"] - r["low"]], [r["high"] - r["difference"]]],
                        fmt=markers[r["pool"]], color=colour[r["verdict"]], capsize=2, ms=4, lw=1)
        ax.axvline(0, color="k", lw=0.8)
        ax.set_yticks(range(len(rows)), rows if ax is axes[0][0] else [""] * len(rows))
        ax.set_ylim(len(rows) - 0.5, -0.5)
        ax.set_title(what, fontsize=8)
        ax.tick_params(labelsize=7)
    handles = [Line2D([], [], marker=markers[p], color="0.3", ls="", label=p) for p in pools]
    handles += [Line2D([], [], marker="s", color=c, ls="", label=v) for v, c in colour.items()]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=7, frameon=False)
    fig.suptitle(f"{name_b} against {name_a}: > 0 means {name_b} is better (95 % interval)", fontsize=9)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


TREND_ROWS = (*VARIANTS, IDENTITY_NAME)


def trend(ablations: list[dict], metrics=TREND_METRICS) -> list[dict]:
    """One record per (learned row every ablation has, or the identity pose where read, metric,
    ablation by its index): the row's metric on the unseen test sets that all of them evaluated,
    pooled over that ablation's seeds, with its 95 % bootstrap interval. Refuses ablations whose
    test sets have different frames or frame-to-frame strides."""
    out = []
    for row in (r for r in TREND_ROWS if all(r in a for a in ablations)):
        sets = sorted(set.intersection(*(set(s) for a in ablations for s in a[row].values())))
        unseen = _pools(sets)[UNSEEN]
        for metric, _, what in metrics:
            cells = [_cells({i: a}, (row,), sorted(a[row]), unseen, metric, UNSEEN) for i, a in enumerate(ablations)]
            if any(c is None for c in cells):
                continue
            frames = {c[i, row][0].shape[1] for i, c in enumerate(cells)}
            if len(frames) > 1:
                raise EndosimError(f"{row}: the ablations' unseen test sets have different frames ({sorted(frames)} "
                                   "blocks); a trend needs the same sequences in all")
            strides = {e["pose"].get("rpe_stride") for a in ablations for per in a[row].values() for t in unseen
                       for e in per[t]} if metric == "rpe_rot_mean" else set()
            if len(strides) > 1:
                raise EndosimError(f"{row}: frame-to-frame steps of {sorted(strides, key=str)} frames in the "
                                   "ablations; a trend needs one stride")
            for i, c in enumerate(cells):
                est, lo, hi = bootstrap_one(*c[i, row])
                out.append({"row": row, "metric": metric, "what": what, "index": i, "seeds": sorted(ablations[i][row]),
                            "estimate": est, "low": lo, "high": hi})
    return out


def trend_markdown(points: list[dict], names: list[str]) -> str:
    """The trend as a Markdown table: a line per row and metric, a column per ablation."""
    if not points:
        return "No row and metric that every ablation evaluated.\n"
    lines = ["Each row on the unseen test sets, pooled over each ablation's seeds, with its 95 % bootstrap "
             "interval (seeds and 150-frame blocks resampled).", "",
             "| row | metric | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    for row, metric in dict.fromkeys((p["row"], p["metric"]) for p in points):
        ps = sorted((p for p in points if p["row"] == row and p["metric"] == metric), key=lambda p: p["index"])
        still = row == IDENTITY_NAME
        cells = [f"{p['estimate']:.4f} [{p['low']:.4f}, {p['high']:.4f}]" + ("" if still else
                 f" ({len(p['seeds'])} seed{'s' * (len(p['seeds']) != 1)})") for p in ps]
        lines.append(f"| {f'{row} pose (baseline)' if still else row} | {ps[0]['what']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def trend_figure(points: list[dict], names: list[str], levels: list[float] | None, level_name: str,
                 png: str | Path) -> None:
    """A panel per metric: every row's value against the level (levels, or the ablations in
    order, labelled by name), with its 95 % interval."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from endosim.atomic import atomic_path
    if not points:
        raise EndosimError("no row and metric that every ablation evaluated: nothing to plot")
    xs = list(levels) if levels is not None else list(range(len(names)))
    panels = [(m, w) for m, _, w in TREND_METRICS if any(p["metric"] == m for p in points)]
    fig, axes = plt.subplots(1, len(panels), figsize=(3.8 * len(panels), 3.2), squeeze=False)
    for ax, (metric, what) in zip(axes[0], panels):
        for row in (r for r in TREND_ROWS if any(p["row"] == r and p["metric"] == metric for p in points)):
            ps = sorted((p for p in points if p["row"] == row and p["metric"] == metric), key=lambda p: p["index"])
            est = np.array([p["estimate"] for p in ps])
            err = np.array([[p["estimate"] - p["low"] for p in ps], [p["high"] - p["estimate"] for p in ps]])
            still = row == IDENTITY_NAME
            ax.errorbar([xs[p["index"]] for p in ps], est, yerr=err, fmt="--" if still else "o-", color="0.4" if still
                        else None, capsize=2, ms=4, lw=1, label=f"{row} pose (baseline)" if still else row)
        ax.set_xticks(xs, [f"{x:g}\n{n}" if levels is not None else n for x, n in zip(xs, names)])
        ax.set_xlabel(level_name, fontsize=8)
        ax.set_title(f"{what}, unseen", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7)
    fig.suptitle("pooled over each ablation's seeds, 95 % bootstrap interval", fontsize=9)
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
