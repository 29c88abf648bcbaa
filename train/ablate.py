"""The paper's ablation in one command: render the six subjects if missing, train every variant
(VARIANTS: a row label -> TrainConfig overrides) once per seed, evaluate each on Subject 1,
Subject 2 and the training subjects, add the trivial and VO pose baselines, write ablation.md
with Tables I and II (mean ± std over seeds of metrics pooled over each test set's pixels
and frames), the pose diagnostics and the verdicts on the paper's claims; or the same on any
data in the format (--train DIR --test DIR ...), e.g. sim-to-real.

Every step is skipped when its output is complete, so re-running continues where a stop left
off: the dataset renders only missing frames, a training run resumes from its last.pt, an
evaluation whose metrics.json exists is read back (train.results: one of another results
version, or none, is refused; `endosim upgrade-results` converts those once).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np
import torch

import endosim
from endosim import EndosimError, ParameterError, format as fmt, lens as lenses, outputs
from endosim.atomic import atomic_write_bytes
from train.baselines import IDENTITY_NAME, MEAN_MOTION_NAME, evaluate_baselines
from train.config import config_to_dict, make_config
from train.convergence import A1_RISE, IMPROVING, POSE_RATIO, ROT_FALL, judge, row_mark
from train.curves import CURVES_PNG, VAL_CSV, plot_rows, read_curve_if_any
from train.data import sequence_folders
from train.eval_report import diagnostics_markdown, tables_markdown
from train.evaluate import evaluate, evaluate_vo
from train.field_angle import field_angle_markdown
from train.losses import LossWeights
from train.methods import VARIANTS
from train.pooling import pool
from train.results import METRICS_FILE, TIMINGS_FILE, VO_NAME, read_evaluation, read_timings, write_timings
from train.sweep import Sweep, require_swept_row, sweep_rows
from train.sweep_report import sweep_section
from train.trainer import CHECKPOINT, train
from train.verdicts import CLAIMS, verdict_lines

__all__ = ["VARIANTS", "DATASETS", "render_subjects", "runnable_variants", "SETUP", "claim_setup", "slug",
           "label_test_sets", "ablate"]

TRAIN_SUBJECTS = (3, 4, 5, 6)        # the paper's split
TEST_SUBJECTS = (1, 2)
VAL_SUBJECT = 7                      # the learning curves' (train --val): never a test subject
# Dataset per preset: frames per subject and render size (the trainer resizes to its own).
DATASETS = {"paper": dict(frames=2000, size=(288, 256)), "medium": dict(frames=600, size=(160, 128)),
            "converge": dict(frames=600, size=(160, 128)),
            "small": dict(frames=300, size=(192, 128)), "smoke": dict(frames=12, size=(64, 64))}


def render_subjects(out: Path, preset: str, seed: int, progress: bool) -> Path:
    """data/subject_1..7 (rendered in a separate process: mitsuba and torch stay apart): the
    paper's six and the validation subject 7 (seed + 7, as `endosim dataset` seeds subject k).
    Finished subjects of the preset's frame count are a finished step, kept as they are even if
    this version would render them otherwise (each meta.json says what made it): with the six
    finished, subject 7 is rendered alone (--shard 6/7 keeps only it)."""
    import subprocess
    spec = DATASETS[preset]
    data = out / "data"

    def finished(k: int) -> bool:
        d = data / f"subject_{k}"
        return fmt.is_sequence(d) and not fmt.is_incomplete(d) and fmt.read_meta(d).get("frames") == spec["frames"]
    paper = all(finished(k) for k in range(1, 7))
    if paper and finished(VAL_SUBJECT):
        return data
    cmd = [sys.executable, "-m", "cli", "dataset", "--subjects", str(VAL_SUBJECT), "--n", str(spec["frames"]),
           "--out", str(data), "--size", "{}x{}".format(*spec["size"]), "--seed", str(seed)]
    if paper:
        cmd += ["--shard", f"{VAL_SUBJECT - 1}/{VAL_SUBJECT}"]
    if preset == "smoke":   # a coarse stomach: seconds
        scene = out / "smoke_scene.toml"
        scene.write_text("[anatomy]\nrings = 160\nsegments = 72\n[texture]\nwidth = 256\nheight = 128\n"
                         "[render]\nspp = 2\n")
        cmd += ["--scene", str(scene)]
    if not progress:
        cmd.append("--quiet")
    subprocess.run(cmd, check=True)
    return data


def _trained(run: Path, cfg, keys: tuple[str, ...] = ("weights",)) -> bool:
    """Whether run/ holds a finished training of cfg; refuses one trained on other data, or
    with other values of the config keys (the loss weights; a swept key)."""
    ckpt = run / CHECKPOINT
    if not ckpt.is_file():
        return False
    saved = torch.load(ckpt, map_location="cpu", weights_only=False)
    data = tuple(saved["config"]["data"])
    if data != cfg.data:
        raise EndosimError(f"{ckpt}: trained on {', '.join(data)}, not on {', '.join(cfg.data)}; "
                           "use another --out")
    ours = config_to_dict(cfg)
    for key in keys:
        if key in saved["config"] and saved["config"][key] != ours[key]:
            raise EndosimError(f"{ckpt}: trained with {key} {saved['config'][key]}, not {ours[key]}; "
                               "use another --out")
    return saved["epoch"] >= cfg.epochs


def runnable_variants(variants: dict, train_dirs: list[Path]) -> tuple[dict, str]:
    """(the variants that can train on this data, a note on those left out): the `known`
    light-aware rows model a spotlight at the camera, so they need spotlit training data."""
    if all(fmt.read_meta(d).get("light", {}).get("mode") == "spot" for d in train_dirs):
        return variants, ""
    kept = {k: v for k, v in variants.items() if v.get("light", "off") != "known"}
    note = " The `+light` rows are left out: the training data is not lit by a spotlight."
    return kept, note if len(kept) < len(variants) else ""


def _evaluated_already(ev_root: Path, test_sets: dict, cfg) -> bool:
    """Whether every test set of a run is evaluated already: then the run needs no checkpoint
    (results kept without their large checkpoints resume without retraining). Refuses
    evaluations of a run trained on other data, as _trained refuses its checkpoint."""
    files = [ev_root / slug(t) / METRICS_FILE for t in test_sets]
    if not all(f.is_file() for f in files):
        return False
    for f in files:
        data = tuple(read_evaluation(f).trained_on or ())
        if data != cfg.data:
            raise EndosimError(f"{f}: evaluates a run trained on {', '.join(data) or 'unknown data'}, "
                               f"not on {', '.join(cfg.data)}; use another --out")
    return True


SETUP = "ablate.json"


def claim_setup(out: Path, preset: str, train_dirs: list[Path], val_dirs: list[Path] = ()) -> outputs.Claim:
    """out/ablate.json records the preset and training data every row of this --out shares
    (the mean-motion baseline and the cached evaluations depend on them); a later call with
    other ones is refused, whichever rows it asks for, so rows added later with --methods
    reuse the finished ones and never mix data. A folder without the file gets one; a file
    that records no validation data is not refused for them (its runs have no curves to mix).
    Refused here; the file is written when the returned claim is entered, and taken away
    again if the ablation then fails before writing anything else (endosim.outputs.Claim), so
    a refused command never leaves a record that refuses the corrected one."""
    def name(d: Path) -> str:     # inside out: relative, so a moved or re-spelled --out still matches
        d, root = Path(d).resolve(), out.resolve()
        return str(d.relative_to(root)) if d.is_relative_to(root) else str(d)

    setup = {"preset": preset, "train": [name(d) for d in train_dirs], "val": [name(d) for d in val_dirs]}
    path = out / SETUP
    if path.is_file():
        saved = json.loads(path.read_text())
        for key, what in (("preset", "--preset"), ("train", "training data"), ("val", "validation data")):
            if (key in saved or key != "val") and saved.get(key) != setup[key]:
                old, new = (", ".join(v) if isinstance(v, list) else v for v in (saved.get(key), setup[key]))
                raise EndosimError(f"{path}: this ablation used {what} {old}, not {new}; use another --out")
    return outputs.Claim(out, setup, folder=True, marker=SETUP)


def _is_pinhole(seq: Path) -> bool:
    return lenses.lens_from_camera_meta(fmt.read_meta(seq).get("camera")).is_pinhole


def slug(label: str) -> str:
    """The folder name of a row or test set label (runs/<slug>, eval/<slug>)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", label).strip("_") or "data"


def ablate(out: str | Path, preset: str = "small", seed: int = 0, variants=None, seeds: int = 1,
           progress: bool = True, train_data: list[str | Path] | None = None,
           test_data: list[str | Path] | None = None, val_data: list[str | Path] | None = None,
           sweep: Sweep | None = None) -> Path:
    """Train every variant with seeds seed, seed+1, ..., seed+seeds-1 (each run in
    out/runs/<variant>/seed_<k>), evaluate it on every test set and on its training data, add
    the identity, mean-motion and VO baselines to Table II, write out/ablation.md.

    variants: a subset of VARIANTS' labels, or a {label: overrides} dict (default: VARIANTS).
    Without train_data: the paper's protocol on rendered subjects (3-6 train, 1 and 2 test).
    With train_data (sequence or dataset folders, all trained on together) and test_data (one or
    more; each is one test set, its sequences pooled): any data in the format, simulated or real.
    Every run is trained with learning curves (train.validation) on validation data: subject 7
    for the paper's split, val_data with train_data (none given: no curves, and a note).
    sweep (train.sweep.parse_sweep): each row whose loss reads the swept weights (every row for
    a TrainConfig key) becomes one row per value, labelled `<row> KEY=<value>`, trained and
    evaluated like any other; ablation.md gains a `## Sweep` section and OUT/sweep.png (each
    metric against the value, with its 95 % bootstrap interval). A value that gives the row's
    own config shares the row's run folder."""
    with contextlib.ExitStack() as claimed:      # out/ablate.json, from claim_setup
        return _ablate(claimed, Path(out), preset, seed, variants, seeds, progress, train_data, test_data,
                       val_data, sweep)


def _config(overrides: dict, data, preset: str, seed: int, val):
    """The TrainConfig of a row (overrides: its method and TrainConfig fields; weights as a
    LossWeights or, from a sweep, a dict of its fields)."""
    settings = dict(overrides)
    if isinstance(settings.get("weights"), dict):
        settings["weights"] = LossWeights(**settings["weights"])
    return make_config(settings.pop("method"), [str(d) for d in data], preset, seed=seed, val=val, **settings)


def _run_folders(variants: dict, bases: dict, base_variants: dict, preset: str, seed: int) -> dict[str, str]:
    """{row: its folder name under runs/ and eval/}: slug(row), or the varied row's own when a
    sweep's value gives exactly its config (so that value reuses that row's runs). Builds every
    row's config first, so that a bad combination is refused before any work."""
    folders = {}
    for label, overrides in variants.items():
        cfg = _config(overrides, (), preset, seed, None)
        base = bases[label]
        same = base != label and cfg == _config(base_variants[base], (), preset, seed, None)
        folders[label] = slug(base if same else label)
    return folders


def _ablate(claimed: contextlib.ExitStack, out: Path, preset: str, seed: int, variants, seeds: int,
            progress: bool, train_data, test_data, val_data, sweep: Sweep | None = None) -> Path:
    if seeds < 1:
        raise ParameterError("seeds", f"must be at least 1, got {seeds}")
    variants, explicit = _chosen_variants(variants)
    if sweep is not None:      # refused before any work
        require_swept_row(sweep, {label: v["method"] for label, v in variants.items()})
        _run_folders(*sweep_rows(variants, sweep, dataclasses.asdict(LossWeights())), variants, preset, seed)
    t0 = time.perf_counter()
    split = _data_split(claimed, out, preset, seed, progress, train_data, test_data, val_data)
    skipped = ""
    if not explicit:
        variants, skipped = runnable_variants(variants, split.train_dirs)
    base_variants, bases = variants, {label: label for label in variants}
    if sweep is not None:
        variants, bases = sweep_rows(variants, sweep, dataclasses.asdict(LossWeights()))
    folders = _run_folders(variants, bases, base_variants, preset, seed)
    evals, stride = _train_and_evaluate(out, variants, folders, split, preset, seed, seeds, sweep, progress)
    _evaluate_baselines(evals, out, split, stride)
    text = split.text + _evaluate_vo(evals, out, split, stride)
    runs = {label: {"sequences": _rows(per_seed)} for label, per_seed in evals.items()}
    learned = {label: evals[label] for label in variants}
    curves = _learning_curves(out, folders, seed, seeds)
    if not split.val_dirs:
        text += (" No validation data (`--val`): the runs have no learning curves, so no row is "
                 "known to have converged and the verdicts do not take it into account.")
    swept = [] if sweep is None else sweep_section(
        learned, sweep, bases, split.train_label, out,
        {label: row_mark([c for _, c in curves[label]]) for label in variants},
        own={label: label != bases[label] and folders[label] == slug(bases[label]) for label in variants},
        **_open_rows(curves))
    report = _report(runs, learned, preset, seed, seeds, _recorded_timings(out), time.perf_counter() - t0,
                     text + skipped, list(split.test_sets)[0], split.train_label, folders, curves, swept)
    atomic_write_bytes(out / "ablation.md", report.encode())
    return out / "ablation.md"


def _chosen_variants(variants) -> tuple[dict, bool]:
    """The rows to run as {label: overrides}, and whether the caller named them (a named row is
    run as asked; the default rows skip what the training data cannot feed)."""
    if variants is None:
        return VARIANTS, False
    if isinstance(variants, dict):
        return variants, True
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise EndosimError(f"unknown variant '{unknown[0]}' (one of {', '.join(VARIANTS)})")
    return {v: VARIANTS[v] for v in variants}, True


@dataclasses.dataclass
class _Split:
    """What an ablation trains, validates and tests on, and the sentence that says so."""
    train_dirs: list[Path]
    val_dirs: list[Path]
    test_sets: dict[str, list[Path]]   # {test set label: its sequences}, the training data last
    train_label: str
    text: str


def _data_split(claimed: contextlib.ExitStack, out: Path, preset: str, seed: int, progress: bool,
                train_data, test_data, val_data) -> _Split:
    """The paper's subjects, rendered into out/data when missing, or the data given; the
    folders claimed for this call."""
    if train_data is None:
        if test_data or val_data:
            raise EndosimError(f"{'--test' if test_data else '--val'} needs --train (without it, the paper's "
                               "subjects are rendered)")
        data = out / "data"
        train_dirs = [data / f"subject_{k}" for k in TRAIN_SUBJECTS]
        val_dirs = [data / f"subject_{VAL_SUBJECT}"]
        claimed.enter_context(claim_setup(out, preset, train_dirs, val_dirs))
        render_subjects(out, preset, seed, progress)
        split = _Split(train_dirs, val_dirs, {f"subject_{k}": [data / f"subject_{k}"] for k in TEST_SUBJECTS},
                       "train (3-6)", "Train on subjects 3-6, test on subjects 1 and 2 (the paper's split); the "
                       "`train (3-6)` row pools the training subjects' pixels and frames.")
    else:
        if not test_data:
            raise EndosimError("--train needs at least one --test data set")
        train_dirs = sequence_folders(train_data)
        val_dirs = sequence_folders(val_data or [])
        test_sets = {label: sequence_folders([t]) for label, t in zip(label_test_sets(test_data), test_data)}
        _refuse_tested(val_dirs, test_sets)
        claimed.enter_context(claim_setup(out, preset, train_dirs, val_dirs))
        names = " ".join(map(str, train_data))
        count = f"{len(train_dirs)} sequence" + ("s" if len(train_dirs) > 1 else "")
        split = _Split(train_dirs, val_dirs, test_sets, f"train ({count})",
                       f"Train on `{names}` ({count}); each test set's row pools its sequences' pixels "
                       "and frames; the `train (...)` row is the training data itself.")
    split.test_sets[split.train_label] = split.train_dirs
    return split


def _train_and_evaluate(out: Path, variants: dict, folders: dict[str, str], split: _Split, preset: str,
                        seed: int, seeds: int, sweep: Sweep | None, progress: bool) -> tuple[dict, int | None]:
    """Every row's runs, trained where not done yet and evaluated on every test set:
    ({row: [per seed {test set: entries}]}, the runs' stride)."""
    evals, stride = {label: [] for label in variants}, None
    # seeds outermost: a run stopped part-way has every row for its first seeds
    for k in range(seed, seed + seeds):
        for label, overrides in variants.items():
            cfg = _config(overrides, split.train_dirs, preset, k, tuple(str(d) for d in split.val_dirs) or None)
            stride = stride or cfg.stride
            run = out / "runs" / folders[label] / f"seed_{k}"
            ev_root = out / "eval" / folders[label] / f"seed_{k}"
            swept = (sweep.key,) if sweep is not None and sweep.key in dataclasses.asdict(cfg) else ()
            if not _evaluated_already(ev_root, split.test_sets, cfg) and not _trained(run, cfg, ("weights", *swept)):
                t = time.perf_counter()
                train(cfg, run, resume=(run / CHECKPOINT).is_file(), progress=progress)
                _record_timing(out, f"{label} seed {k}", time.perf_counter() - t)
            # figures for the first seed's test sets only (ablation.md links those)
            evals[label].append(_evaluated(ev_root, split.test_sets, lambda seqs, ev, run=run, k=k: evaluate(
                run / CHECKPOINT, seqs, ev, figures=k == seed and ev.name != slug(split.train_label))))
    return evals, stride


def _evaluate_baselines(evals: dict, out: Path, split: _Split, stride: int | None) -> None:
    """The identity and mean-motion rows into evals, read back or computed (seconds) per test set."""
    for name in (IDENTITY_NAME, MEAN_MOTION_NAME):
        evals[name] = [{}]
    for label, seqs in split.test_sets.items():
        folder = out / "eval" / "baselines" / slug(label)
        saved = {n: folder / n.replace(" ", "_") / METRICS_FILE for n in (IDENTITY_NAME, MEAN_MOTION_NAME)}
        results = {n: read_evaluation(p) for n, p in saved.items() if p.is_file()}
        if len(results) < len(saved):
            results = evaluate_baselines(split.train_dirs, seqs, folder, stride=stride or 1)
        for n, r in results.items():
            evals[n][0][label] = r.entries()


def _evaluate_vo(evals: dict, out: Path, split: _Split, stride: int | None) -> str:
    """The VO row into evals (its RPE at the networks' stride), on the pinhole test sets only:
    OpenCV's essential-matrix tracking needs a pinhole. Returns the sentence naming the sets
    it left out ("" when none)."""
    pinhole_sets = {t: seqs for t, seqs in split.test_sets.items() if all(_is_pinhole(d) for d in seqs)}
    vo = functools.partial(evaluate_vo, stride=stride or 1)
    evals[VO_NAME] = [_evaluated(out / "eval" / "vo", pinhole_sets, vo,
                                 valid=lambda r: all(e["pose"].get("rpe_stride") == (stride or 1)
                                                     for e in r.entries()))]
    if len(pinhole_sets) == len(split.test_sets):
        return ""
    return (f" `{VO_NAME}` has no row on "
            + ", ".join(f"`{t}`" for t in split.test_sets if t not in pinhole_sets)
            + ": a wide-angle lens (OpenCV's essential-matrix tracking needs a pinhole).")


def label_test_sets(test_data: list[str | Path]) -> list[str]:
    """Each --test set's label (its row in the tables, its folder eval/<row>/seed_<k>/<label>): the
    folder's name, so that `subject_1`, `../data/subject_1` and an absolute path all pair with the
    paper's split in `compare`; the paths as given where two sets share a name."""
    names = [Path(t).resolve().name for t in test_data]
    return names if len(set(names)) == len(names) else [str(t) for t in test_data]


def _refuse_tested(val_dirs: list[Path], test_sets: dict[str, list[Path]]) -> None:
    """The curves judge training on data no verdict is read on: a validation sequence that is
    also in a test set is refused in one line."""
    tested = {d.resolve(): label for label, seqs in test_sets.items() for d in seqs}
    for d in val_dirs:
        if d.resolve() in tested:
            raise EndosimError(f"--val {d}: is also in the test set {tested[d.resolve()]}; validate on "
                               "data that no verdict is read on")


def _learning_curves(out: Path, folders: dict[str, str], seed: int, seeds: int) -> dict[str, list]:
    """{row: [(curve or None, Convergence) per seed]} from each run's val.csv (train.curves'
    reader; folders: row -> its folder under runs/); a run without one (trained without --val,
    or with no val.csv kept) is `no curve`."""
    out_curves = {}
    for label, folder in folders.items():
        per_seed = []
        for k in range(seed, seed + seeds):
            curve = read_curve_if_any(out / "runs" / folder / f"seed_{k}" / VAL_CSV)
            per_seed.append((curve, judge(curve)))
        out_curves[label] = per_seed
    drawn = {label: [c for c, _ in per_seed if c is not None and len(c)] for label, per_seed in out_curves.items()}
    if any(drawn.values()):
        plot_rows({label: cs for label, cs in drawn.items() if cs}, out / CURVES_PNG,
                  "validation curves: one colour per row, one line per seed")
    return out_curves


def _convergence_markdown(curves: dict[str, list], seed: int) -> list[str]:
    """The `## Learning curves` section: the rule, the figure, one line per run."""
    drawn = any(c is not None and len(c) for per_seed in curves.values() for c, _ in per_seed)
    where = (f"all of them are drawn in [curves.png]({CURVES_PNG})" if drawn else
             "no run here has one (trained without validation data, or without a val.csv)")
    lines = ["## Learning curves", "",
             f"Every run is scored on the validation data during training (`RUN/val.csv`, "
             f"`RUN/curves.png`); {where}. A run is "
             f"`converged` when, over its last quarter of steps, its smoothed validation a1 rose by "
             f"less than {A1_RISE:g} and its rotation error fell by less than {ROT_FALL:g} degrees "
             "(smoothed: the Theil-Sen slope over the quarter's evaluations times its length; "
             "docs/ablation.md). A row is `converged` when every seed is. The rule cannot tell a "
             "pose network that never left identity from one that has learnt: `rotation / identity` "
             "is the last evaluation's rotation error over identity's on the same pairs, and above "
             f"{POSE_RATIO:g} the pose is `at identity`, which leaves the row's pose verdicts open.", "",
             "| row | seed | steps | a1 rise | rotation fall ° | rotation / identity | verdict |",
             "|---|---|---|---|---|---|---|"]
    for label, per_seed in curves.items():
        for k, (_, c) in enumerate(per_seed, start=seed):
            cells = [_signed(c.a1_rise, 4), _signed(c.rot_fall, 3)] if c.steps else ["-", "-"]
            ratio = "-" if c.rot_ratio != c.rot_ratio else f"{c.rot_ratio:.2f}"
            ratio += " (at identity)" if c.pose_at_identity else ""
            lines.append(f"| {label} | {k} | {c.steps or '-'} | " + " | ".join(cells) + f" | {ratio} | {c.text} |")
    return lines + [""]


def _signed(v: float, digits: int) -> str:
    return "-" if v != v else f"{v:+.{digits}f}"


def _recorded_timings(out: Path) -> dict[str, float]:
    """{"<row> seed <k>": seconds} of every training this --out has run, in any call, from
    out/timings.json (train.results), so that a report written later still has them. A call
    stopped before its run finished records nothing: a resumed run counts the call that
    finished it."""
    path = out / TIMINGS_FILE
    return read_timings(path) if path.is_file() else {}


def _record_timing(out: Path, run: str, seconds: float) -> None:
    known = _recorded_timings(out)
    known[run] = known.get(run, 0.0) + seconds
    write_timings(known, out / TIMINGS_FILE)


def _evaluated(folder: Path, test_sets: dict, evaluate_one, valid=None) -> dict[str, list[dict]]:
    """{test set label: [per-sequence entries]}; each set is evaluated into folder/<label>/
    once, and read back from its metrics.json (train.results.read_evaluation) when re-run,
    unless valid(result) says it was made with other settings (VO's steps at another stride:
    evaluated again, there is no network to reuse)."""
    rows = {}
    for label, seqs in test_sets.items():
        ev = folder / slug(label)
        result = read_evaluation(ev / METRICS_FILE) if (ev / METRICS_FILE).is_file() else None
        if result is None or (valid is not None and not valid(result)):
            result = evaluate_one(seqs, ev)
        rows[label] = result.entries()
    return rows


def _rows(per_seed: list[dict[str, list[dict]]]) -> dict[str, dict]:
    """{test set: {kind: {metric: value}}}: each seed's metrics pooled over the set's sequences
    (train.pooling), then over seeds a float (one seed) or [mean, std] (std with ddof 1)."""
    out = {}
    for label in per_seed[0]:
        pooled = [pool(seed[label]) for seed in per_seed]
        out[label] = {kind: {k: _spread([p[kind].get(k) for p in pooled]) for k in pooled[0][kind]
                             if k != "frames"}
                      for kind in pooled[0]}
    return out


def _spread(values: list) -> float | list:
    xs = np.array([np.nan if v is None else v for v in values], dtype=float)
    if len(xs) == 1:
        return float(xs[0])
    ok = xs[np.isfinite(xs)]
    return [float(ok.mean()) if ok.size else float("nan"),
            float(ok.std(ddof=1)) if ok.size > 1 else float("nan")]


def _open_rows(curves: dict[str, list]) -> dict[str, set[str]]:
    """The rows some seed of which leaves a verdict open: still improving, or (for pose) with its
    pose network at identity (train.verdicts)."""
    return {"still_improving": {label for label, per_seed in curves.items()
                                if any(c.status == IMPROVING for _, c in per_seed)},
            "pose_at_identity": {label for label, per_seed in curves.items()
                                 if any(c.pose_at_identity for _, c in per_seed)}}


def _report(runs: dict, learned: dict, preset: str, seed: int, seeds: int, timings: dict,
            seconds: float, split: str, first_set: str, train_label: str, folders: dict[str, str],
            curves: dict[str, list], swept: list[str] = ()) -> str:
    from importlib.metadata import version  # not `import mitsuba`: train never imports it
    versions = (f"endosim {endosim.__version__}, python {platform.python_version()}, torch "
                f"{torch.__version__}, mitsuba {version('mitsuba')}, opencv {version('opencv-python-headless')}")
    seed_text = f"seed {seed}" if seeds == 1 else f"seeds {seed}-{seed + seeds - 1}"
    marks = {label: row_mark([c for _, c in per_seed]) for label, per_seed in curves.items()}
    lines = [f"# Ablation: preset `{preset}`, {seed_text}", "", split,
             "Best value per column among the methods on the same data in bold"
             + ("" if seeds == 1 else f"; learned rows are mean \u00b1 std (ddof 1) over {seeds} seeds, "
                "each seed's metrics pooled over the set's pixels and frames") + ". "
             f"`{VO_NAME}` is the classical monocular visual-odometry baseline (no depth); `tracked` "
             f"is the fraction of frame-to-frame steps it could estimate. `{IDENTITY_NAME}` predicts no "
             f"motion, `{MEAN_MOTION_NAME}` the training data's mean step at the training stride, at "
             "every step (each group starting at its reference pose); they learn nothing from images.",
             "Each learned row's `training` column says whether it had stopped improving on the "
             "validation data ([Learning curves](#learning-curves)).",
             "", tables_markdown(runs, marks=marks), diagnostics_markdown({m: runs[m] for m in learned}),
             field_angle_markdown({m: runs[m] for m in learned}),
             "## Verdicts", "",
             "Paired differences (> 0 supports the claim) with 95 % bootstrap intervals: seeds "
             "resampled in pairs by seed index, 150-frame blocks resampled alike for both rows; "
             f"`train` is the `{train_label}` row, `unseen` every other test set pooled; a1 is "
             "pooled over pixels, rot_mean over frames, rpe_rot_mean over frame-to-frame steps.", ""]
    lines += verdict_lines(learned, train_label, CLAIMS, **_open_rows(curves))
    lines += [""] + list(swept) + _convergence_markdown(curves, seed)
    lines += ["## Figures", ""]
    if any(c is not None and len(c) for per_seed in curves.values() for c, _ in per_seed):
        lines.append(f"- learning curves of every run: [`{CURVES_PNG}`]({CURVES_PNG}); per run "
                     f"`runs/<row>/seed_<k>/{CURVES_PNG}` and `{VAL_CSV}`")
    first = slug(first_set)
    for m, folder in folders.items():
        lines.append(f"- {m}: `eval/{folder}/seed_{seed}/{first}/` (depth grid, trajectory and point "
                     "clouds per sequence)")
    lines.append(f"- {VO_NAME}: `eval/vo/{first}/trajectory_<sequence>.png`")
    lines += ["", "## How this was made", "", f"- command: `{' '.join(sys.argv)}`",
              f"- versions: {versions}",
              "- training time (s, every run trained into this folder, timings.json): "
              + (json.dumps({k: round(v) for k, v in timings.items()}) if timings else "none recorded"),
              f"- whole run: {seconds:.0f} s", ""]
    return "\n".join(lines)
