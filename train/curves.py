"""RUN/val.csv, a run's learning curve: its one writer, its one typed reader, and its figures.

The file (version 1) is a first line ``# endosim val.csv version 1``, a header of COLUMNS and
one row per evaluation (train.validation), in step order:

- ``step``: training steps done when the networks were evaluated;
- ``a1``: depth a1, one least-squares scale per validation sequence over its chosen frames,
  pooled over the sequences' pixels;
- ``rot_deg``, ``tdir_deg``: mean frame-to-frame rotation error and translation direction
  error (degrees) of the chosen pairs at the training stride;
- ``identity_rot_deg``, ``constant_depth_a1``, ``mean_motion_tdir_deg``: the reference lines
  on the same frames and pairs (the same in every row): no motion's rotation error, one constant
  depth's a1, the training data's mean step's direction error (empty without training poses);
- ``eval_s``, ``eval_cpu_s``: the evaluation's wall time and the CPU time of the process's
  threads during it, in seconds (a cost to set against training's: the CPU time is not
  lengthened by other work on a shared machine).

A value that could not be computed is written empty and read as nan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from endosim import EndosimError
from endosim.atomic import atomic_path, atomic_write_bytes

__all__ = [
    "VAL_CSV", "CURVES_PNG", "FIRST_LINE", "COLUMNS", "Curve", "curve_from_rows", "write_curve", "read_curve",
    "read_curve_if_any", "truncate_curve", "plot_curve", "plot_rows",
]

VAL_CSV = "val.csv"
CURVES_PNG = "curves.png"
VERSION = 1
FIRST_LINE = f"# endosim val.csv version {VERSION}"
COLUMNS = ("step", "a1", "rot_deg", "tdir_deg", "identity_rot_deg", "constant_depth_a1",
           "mean_motion_tdir_deg", "eval_s", "eval_cpu_s")
# The panels: (metric, its reference line, title)
PANELS = (("a1", "constant_depth_a1", "depth a1 (higher is better)"),
          ("rot_deg", "identity_rot_deg", "rotation error, degrees"),
          ("tdir_deg", "mean_motion_tdir_deg", "translation direction error, degrees"))
REFERENCE_NAMES = {"constant_depth_a1": "constant depth", "identity_rot_deg": "identity",
                   "mean_motion_tdir_deg": "mean motion"}


@dataclass(frozen=True)
class Curve:
    """A read val.csv: one array per column (steps as ints), rows in step order."""
    path: Path
    columns: dict[str, np.ndarray]

    @property
    def steps(self) -> np.ndarray:
        return self.columns["step"]

    def __len__(self) -> int:
        return len(self.steps)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def reference(self, name: str) -> float:
        """A reference line's value (the last row's; nan for an empty curve)."""
        return float(self.columns[name][-1]) if len(self) else float("nan")


def curve_from_rows(path: Path, rows: list[dict]) -> Curve:
    """The Curve of rows not yet written (what the file will read back as)."""
    columns = {c: np.array([np.nan if r.get(c) is None else r[c] for r in rows], dtype=np.float64)
               for c in COLUMNS}
    columns["step"] = columns["step"].astype(np.int64)
    return Curve(Path(path), columns)


def _cell(v) -> str:
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return "" if v is None or not math.isfinite(v) else f"{v:.6g}"


def write_curve(path: Path, rows: list[dict]) -> None:
    """The whole file from its rows (dicts keyed by COLUMNS), atomically: a crash leaves the
    previous file, never half of one."""
    lines = [FIRST_LINE, ",".join(COLUMNS)] + [",".join(_cell(r.get(c)) for c in COLUMNS) for r in rows]
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode())


def read_curve(path: str | Path) -> Curve:
    """The typed reader: a Curve, or a one-line EndosimError naming the file and what is wrong
    (another version, other columns, a value that is not a number, steps out of order)."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise EndosimError(f"{path}: cannot be read ({e})") from None
    if not lines or lines[0].strip() != FIRST_LINE:
        found = lines[0].strip()[:60] if lines else "an empty file"
        raise EndosimError(f"{path}: not a val.csv of version {VERSION} (first line {found!r})")
    if len(lines) < 2 or tuple(lines[1].strip().split(",")) != COLUMNS:
        raise EndosimError(f"{path}: the header must be {','.join(COLUMNS)}")
    rows = []
    for n, line in enumerate(lines[2:], start=3):
        cells = line.strip().split(",")
        if len(cells) != len(COLUMNS):
            raise EndosimError(f"{path}: line {n} has {len(cells)} values, not {len(COLUMNS)}")
        try:
            rows.append([float(c) if c else float("nan") for c in cells])
        except ValueError:
            raise EndosimError(f"{path}: line {n} holds a value that is not a number") from None
    table = np.array(rows, dtype=np.float64).reshape(len(rows), len(COLUMNS))
    steps = table[:, 0]
    if not np.all(np.isfinite(steps)) or np.any(steps != np.round(steps)) or np.any(np.diff(steps) <= 0):
        raise EndosimError(f"{path}: steps must be whole numbers in increasing order")
    columns = {c: table[:, k] for k, c in enumerate(COLUMNS)}
    columns["step"] = steps.astype(np.int64)
    return Curve(path, columns)


def read_curve_if_any(path: str | Path) -> Curve | None:
    """None where a run has no val.csv (trained without --val, or before curves existed)."""
    return read_curve(path) if Path(path).is_file() else None


def truncate_curve(path: Path, step: int) -> list[dict]:
    """Drop the rows past `step` (a resumed run's checkpoint: like the trainer's log) and
    return the kept rows; none when there is no file."""
    if not path.is_file():
        return []
    curve = read_curve(path)
    keep = [{c: (int(curve[c][k]) if c == "step" else float(curve[c][k])) for c in COLUMNS}
            for k in range(len(curve)) if curve.steps[k] <= step]
    if len(keep) < len(curve):
        write_curve(path, keep)
    return keep


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, png: Path, plt) -> None:
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)


def plot_curve(curve: Curve, png: Path, title: str = "") -> None:
    """RUN/curves.png: one panel per metric against the step, its reference as a dashed line."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(PANELS), figsize=(3.4 * len(PANELS), 2.9), squeeze=False)
    for ax, (key, ref, label) in zip(axes[0], PANELS):
        ax.plot(curve.steps, curve[key], "o-", lw=1.0, ms=2.5, label="validation")
        if math.isfinite(curve.reference(ref)):
            ax.axhline(curve.reference(ref), ls="--", color="0.4", lw=0.9, label=REFERENCE_NAMES[ref])
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    _save(fig, png, plt)


def plot_rows(curves: dict[str, list[Curve]], png: Path, title: str = "") -> None:
    """Every row's curves on one figure (the ablation's): a panel per metric, a colour per row,
    a thin line per seed, each reference as a dashed grey line (the first curve's: every run of
    an ablation is validated on the same frames and pairs)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(PANELS), figsize=(3.8 * len(PANELS), 3.2), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    first = next((c for runs in curves.values() for c in runs if len(c)), None)
    for ax, (key, ref, label) in zip(axes[0], PANELS):
        for n, (row, runs) in enumerate(curves.items()):
            for k, c in enumerate(runs):
                ax.plot(c.steps, c[key], lw=0.8, alpha=0.8, color=colours[n % len(colours)],
                        label=row if k == 0 else None)
        if first is not None and math.isfinite(first.reference(ref)):
            ax.axhline(first.reference(ref), ls="--", color="0.4", lw=0.9, label=REFERENCE_NAMES[ref])
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    _save(fig, png, plt)
