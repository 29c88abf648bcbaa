"""The paper's ablation in one command: render the six subjects if missing, train every method,
evaluate each on Subject 1, Subject 2 and the training subjects, write ablation.md; or the same
on any data in the format (--train DIR --test DIR ...), e.g. sim-to-real.

Every step is skipped when its output is complete, so re-running continues where a stop left
off: the dataset renders only missing frames, a training run resumes from its last.pt, an
evaluation whose metrics.json exists is read back.
"""

from __future__ import annotations

import json
import platform
import re
import sys
import time
from pathlib import Path

import torch

import endosim
from endosim import EndosimError
from endosim import format as fmt
from train.data import sequence_folders
from train.evaluate import VO_NAME, evaluate, evaluate_vo, tables_markdown
from train.losses import METHODS
from train.trainer import CHECKPOINT, make_config, train

TRAIN_SUBJECTS = (3, 4, 5, 6)        # the paper's split
TEST_SUBJECTS = (1, 2)
# Dataset per preset: frames per subject and render size (the trainer resizes to its own).
DATASETS = {"paper": dict(frames=2000, size=(288, 256)), "small": dict(frames=300, size=(192, 128)),
            "smoke": dict(frames=12, size=(64, 64))}


def render_subjects(out: Path, preset: str, seed: int, progress: bool) -> Path:
    """data/subject_1..6 (rendered in a separate process: mitsuba and torch stay apart)."""
    import subprocess
    spec = DATASETS[preset]
    data = out / "data"
    cmd = [sys.executable, "-m", "endosim.cli", "dataset", "--subjects", "6", "--n", str(spec["frames"]),
           "--out", str(data), "--size", "{}x{}".format(*spec["size"]), "--seed", str(seed)]
    if preset == "smoke":   # a coarse stomach: seconds
        scene = out / "smoke_scene.toml"
        scene.write_text("[anatomy]\nrings = 160\nsegments = 72\n[texture]\nwidth = 256\nheight = 128\n"
                         "[light]\nmode = \"flat\"\n[render]\nspp = 2\n")
        cmd += ["--scene", str(scene)]
    if not progress:
        cmd.append("--quiet")
    subprocess.run(cmd, check=True)
    return data


def _trained(run: Path, cfg) -> bool:
    """Whether run/ holds a finished training of cfg; refuses one trained on other data."""
    ckpt = run / CHECKPOINT
    if not ckpt.is_file():
        return False
    saved = torch.load(ckpt, map_location="cpu", weights_only=False)
    data = tuple(saved["config"]["data"])
    if data != cfg.data:
        raise EndosimError(f"{ckpt}: trained on {', '.join(data)}, not on {', '.join(cfg.data)}; "
                           "use another --out")
    return saved["epoch"] >= cfg.epochs


def _slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", label).strip("_") or "data"


def ablate(out: str | Path, preset: str = "small", seed: int = 0, methods=METHODS,
           progress: bool = True, train_data: list[str | Path] | None = None,
           test_data: list[str | Path] | None = None) -> Path:
    """Train every method, evaluate it on every test set and on its training data, add the VO
    baseline to Table II, write out/ablation.md.

    Without train_data: the paper's protocol on rendered subjects (3-6 train, 1 and 2 test).
    With train_data (sequence or dataset folders, all trained on together) and test_data (one or
    more; each is one test set, its sequences' metrics averaged): any data in the format,
    simulated or real."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if train_data is None:
        if test_data:
            raise EndosimError("--test needs --train (without both, the paper's subjects are rendered)")
        data = render_subjects(out, preset, seed, progress)
        train_dirs = [data / f"subject_{k}" for k in TRAIN_SUBJECTS]
        test_sets = {f"subject_{k}": [data / f"subject_{k}"] for k in TEST_SUBJECTS}
        test_sets["train (3-6)"] = train_dirs
        split = ("Train on subjects 3-6, test on subjects 1 and 2 (the paper's split); the "
                 "`train (3-6)` row is the mean over the training subjects.")
    else:
        if not test_data:
            raise EndosimError("--train needs at least one --test data set")
        train_dirs = sequence_folders(train_data)
        names = " ".join(map(str, train_data))
        test_sets = {str(t): sequence_folders([t]) for t in test_data}
        count = f"{len(train_dirs)} sequence" + ("s" if len(train_dirs) > 1 else "")
        test_sets[f"train ({count})"] = train_dirs
        split = (f"Train on `{names}` ({count}); each test set's row is the "
                 "mean over its sequences; the `train (...)` row is the training data itself.")
    runs, timings = {}, {}
    for method in methods:
        cfg = make_config(method, [str(d) for d in train_dirs], preset, seed=seed)
        run = out / "runs" / method
        if not _trained(run, cfg):
            t = time.perf_counter()
            train(cfg, run, resume=(run / CHECKPOINT).is_file(), progress=progress)
            timings[method] = time.perf_counter() - t
        runs[method] = _evaluated(out / "eval" / method, test_sets,
                                  lambda seqs, ev: evaluate(run / CHECKPOINT, seqs, ev))
    runs[VO_NAME] = _evaluated(out / "eval" / "vo", test_sets, evaluate_vo)
    text = _report(runs, preset, seed, timings, time.perf_counter() - t0, split, list(test_sets)[0])
    fmt.atomic_write_bytes(out / "ablation.md", text.encode())
    return out / "ablation.md"


def _evaluated(folder: Path, test_sets: dict, evaluate_one) -> dict:
    """{"sequences": {label: mean metrics}} over the test sets; each set is evaluated into
    folder/<label>/ once, and read back from its metrics.json when re-run."""
    rows = {}
    for label, seqs in test_sets.items():
        ev = folder / _slug(label)
        if (ev / "metrics.json").is_file():
            result = json.loads((ev / "metrics.json").read_text())
        else:
            result = evaluate_one(seqs, ev)
        rows[label] = _mean(list(result["sequences"].values()))
    return {"sequences": rows}


def _mean(entries: list[dict]) -> dict:
    """The mean of each numeric metric over sequences, per kind (depth, pose) they all have."""
    kinds = [k for k in ("depth", "pose") if all(k in e for e in entries)]
    return {kind: {k: sum(e[kind][k] for e in entries) / len(entries)
                   for k, v in entries[0][kind].items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
            for kind in kinds}


def _report(runs: dict, preset: str, seed: int, timings: dict, seconds: float, split: str,
            first_set: str) -> str:
    from importlib.metadata import version   # not `import mitsuba`: train never imports it
    versions = (f"endosim {endosim.__version__}, python {platform.python_version()}, torch "
                f"{torch.__version__}, mitsuba {version('mitsuba')}, opencv {version('opencv-python-headless')}")
    lines = [f"# Ablation: preset `{preset}`, seed {seed}", "", split,
             f"Best value per column among the methods on the same data in bold. `{VO_NAME}` is the "
             "classical monocular visual-odometry baseline (no depth); `tracked` is the fraction of "
             "frame-to-frame steps it could estimate.", "", tables_markdown(runs), "## Figures", ""]
    first = _slug(first_set)
    for m in runs:
        if m == VO_NAME:
            lines.append(f"- {m}: `eval/vo/{first}/trajectory_<sequence>.png`")
        else:
            lines.append(f"- {m}: `eval/{m}/{first}/` (depth grid, trajectory and point clouds per sequence)")
    lines += ["", "## How this was made", "", f"- command: `{' '.join(sys.argv)}`",
              f"- versions: {versions}",
              "- training time this run (s): "
              + (json.dumps({k: round(v) for k, v in timings.items()}) if timings else "all cached"),
              f"- whole run: {seconds:.0f} s", ""]
    return "\n".join(lines)
