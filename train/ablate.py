"""The paper's ablation in one command: render the six subjects if missing, train every method,
evaluate each on Subject 1, Subject 2 and the training subjects, write ablation.md.

Every step is skipped when its output is complete, so re-running continues where a stop left
off: the dataset renders only missing frames, a training run resumes from its last.pt, an
evaluation whose metrics.json exists is read back.
"""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path

import torch

import endosim
from endosim import format as fmt
from train.evaluate import evaluate, tables_markdown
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


def _trained(run: Path, epochs: int) -> bool:
    ckpt = run / CHECKPOINT
    return ckpt.is_file() and torch.load(ckpt, map_location="cpu", weights_only=False)["epoch"] >= epochs


def ablate(out: str | Path, preset: str = "small", seed: int = 0, methods=METHODS,
           progress: bool = True) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = render_subjects(out, preset, seed, progress)
    train_dirs = [str(data / f"subject_{k}") for k in TRAIN_SUBJECTS]
    runs, timings = {}, {}
    for method in methods:
        cfg = make_config(method, train_dirs, preset, seed=seed)
        run = out / "runs" / method
        if not _trained(run, cfg.epochs):
            t = time.perf_counter()
            train(cfg, run, resume=(run / CHECKPOINT).is_file(), progress=progress)
            timings[method] = time.perf_counter() - t
        ev = out / "eval" / method
        if (ev / "metrics.json").is_file():
            result = json.loads((ev / "metrics.json").read_text())
        else:
            result = evaluate(run / CHECKPOINT, [data / f"subject_{k}" for k in TEST_SUBJECTS + TRAIN_SUBJECTS], ev)
        runs[method] = _with_training_row(result)
    text = _report(runs, preset, seed, timings, time.perf_counter() - t0)
    fmt.atomic_write_bytes(out / "ablation.md", text.encode())
    return out / "ablation.md"


def _with_training_row(result: dict) -> dict:
    """Subjects 1 and 2 as they are, and one 'train (3-6)' row: the mean of the training
    subjects' metrics."""
    seqs = result["sequences"]
    train_rows = [seqs[f"subject_{k}"] for k in TRAIN_SUBJECTS if f"subject_{k}" in seqs]
    rows = {f"subject_{k}": seqs[f"subject_{k}"] for k in TEST_SUBJECTS}
    rows["train (3-6)"] = {kind: {k: sum(r[kind][k] for r in train_rows) / len(train_rows)
                                  for k in train_rows[0][kind] if isinstance(train_rows[0][kind][k], (int, float))}
                           for kind in ("depth", "pose")}
    return {**result, "sequences": rows}


def _report(runs: dict, preset: str, seed: int, timings: dict, seconds: float) -> str:
    from importlib.metadata import version   # not `import mitsuba`: train never imports it
    versions = (f"endosim {endosim.__version__}, python {platform.python_version()}, torch "
                f"{torch.__version__}, mitsuba {version('mitsuba')}")
    lines = [f"# Ablation: preset `{preset}`, seed {seed}", "",
             "Train on subjects 3-6, test on subjects 1 and 2 (the paper's split); the `train (3-6)` "
             "row is the mean over the training subjects. Best value per column among the methods on "
             "the same data in bold.", "", tables_markdown(runs), "## Figures", ""]
    for m in runs:
        lines.append(f"- {m}: `eval/{m}/depth_subject_1.png`, `eval/{m}/trajectory_subject_1.png`, "
                     f"`eval/{m}/cloud_subject_1_pred.ply`")
    lines += ["", "## How this was made", "", f"- command: `{' '.join(sys.argv)}`",
              f"- versions: {versions}",
              "- training time this run (s): "
              + (json.dumps({k: round(v) for k, v in timings.items()}) if timings else "all cached"),
              f"- whole run: {seconds:.0f} s", ""]
    return "\n".join(lines)
