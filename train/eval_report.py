"""The reports of an evaluation (train.evaluate scores it): Tables I and II and the pose
diagnostics as Markdown, and per sequence the figures of the paper: the depth grid (Fig. 4),
one frame as a coloured point cloud (PLY, Fig. 5) and the trajectory of one group (Fig. 6).
The tables read results laid out as metrics.json is (train.results), or pooled alike by ablate.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from endosim import lens as lenses
from endosim.atomic import atomic_path, atomic_write_bytes
from train.baselines import IDENTITY_NAME, MEAN_MOTION_NAME
from train.cells import cell_text, mean_std
from train.data import load_image, resize_intrinsics
from train.diagnostics import flatten
from train.protocols import HIGHER_IS_BETTER, TABLE_KEYS, TITLES
from train.results import VO_NAME

__all__ = [
    "tables_markdown", "diagnostics_markdown", "sequence_figures", "depth_figure", "trajectory_figure",
    "write_point_cloud",
]

# Rows that learn nothing from images; every other row of Table II is checked against mean motion.
NOT_LEARNED = (VO_NAME, IDENTITY_NAME, MEAN_MOTION_NAME)
DAGGER = "\u2020"


def tables_markdown(runs: dict[str, dict], protocol: str = "paper", marks: dict[str, str] | None = None) -> str:
    """Tables I (depth) and II (pose) in the paper's layout: one row per method and data set;
    with several methods, the best value per column among the methods on the same data is in
    bold (highest accuracy, lowest error). A run without depth (the VO baseline) has no row in
    Table I; Table II gets a `tracked` column when a run reports one. A value may be a float or
    [mean, std] over seeds (written "mean \u00b1 std", ranked by the mean). Where a `mean motion`
    row exists, a learned row's trans_mean, rot_mean or rpe_rot_mean that does not beat it on the same data
    gets a \u2020. protocol (train.protocols) picks the columns and titles; all runs must share it.
    marks: {method: text} adds a `training` column after `data` (the ablation's convergence
    marks, train.convergence); "-" for a method without one."""
    marked = []

    def table(kind: str, keys: tuple[str, ...], higher_is_better: set[str]) -> str:
        rows = [(m, s, r["sequences"][s][kind]) for m, r in runs.items() for s in r["sequences"]
                if kind in r["sequences"][s]]
        if any("tracked" in v for _, _, v in rows):
            keys = keys + ("tracked",)
        lead = ["method", "data"] + (["training"] if marks is not None else [])
        lines = ["| " + " | ".join(lead + list(keys)) + " |", "|" + "---|" * (len(lead) + len(keys))]
        for m, s, v in sorted(rows, key=lambda row: row[1]):
            rivals = [w for _, s2, w in rows if s2 == s]
            floor = next((w for m2, s2, w in rows if m2 == MEAN_MOTION_NAME and s2 == s), None)
            cells = []
            for k in keys:
                mean = mean_std(v[k])[0] if k in v else None
                if mean is None:
                    cells.append("-")
                    continue
                pick = max if k in higher_is_better else min
                means = [mean_std(w[k])[0] for w in rivals if k in w]
                best = len(rivals) > 1 and k != "tracked" and mean == pick(x for x in means if x is not None)
                text = f"**{cell_text(v[k])}**" if best else cell_text(v[k])
                if (kind == "pose" and k in ("trans_mean", "rot_mean", "rpe_rot_mean") and floor is not None
                        and m not in NOT_LEARNED and k in floor and mean >= mean_std(floor[k])[0]):
                    text += " " + DAGGER
                    marked.append(m)
                cells.append(text)
            mark = [marks.get(m, "-")] if marks is not None else []
            lines.append("| " + " | ".join([m, s] + mark + cells) + " |")
        return "\n".join(lines)
    depth_keys, pose_keys = TABLE_KEYS[protocol]
    depth = table("depth", depth_keys, HIGHER_IS_BETTER)
    pose = table("pose", pose_keys, set())
    depth_title, pose_title = TITLES[protocol]
    legend = (f"\n\n{DAGGER} does not beat `{MEAN_MOTION_NAME}` (the training data's mean step, applied "
              "at every step) on the same data in this column." if marked else "")
    return (f"## Table I: {depth_title}\n\n" + depth + f"\n\n## Table II: {pose_title}\n\n"
            + pose + legend + "\n")


DIAGNOSTIC_COLUMNS = (("step mm", "true_step_mm"), ("step \u00b0", "true_step_deg"),
                      ("(a, a) mm", "identity_pair_mm"), ("(a, a) \u00b0", "identity_pair_deg"),
                      ("reversal mm", "reversal_mm"), ("reversal \u00b0", "reversal_deg"),
                      ("corr rot x/y/z", ("corr_rot_x", "corr_rot_y", "corr_rot_z")),
                      ("corr trans x/y/z", ("corr_trans_x", "corr_trans_y", "corr_trans_z")),
                      ("slope trans", "stride_slope_trans"), ("slope rot", "stride_slope_rot"))


def diagnostics_markdown(runs: dict[str, dict]) -> str:
    """The pose diagnostics (train.diagnostics) as a table, one row per method and data set
    holding `pose_diagnostics` (nested as evaluate writes it, or flat; values may be [mean,
    std], of which the mean is shown); "-" where a value could not be computed."""
    rows = [(m, s, flatten(r["sequences"][s]["pose_diagnostics"])) for m, r in runs.items()
            for s in r["sequences"] if "pose_diagnostics" in r["sequences"][s]]
    if not rows:
        return ""
    lines = ["## Pose diagnostics: does the network measure motion or remember it?", "",
             "Pairs at the training stride unless said otherwise. `step`: the true motion of one "
             "step; `(a, a)`: the motion predicted for a frame paired with itself (0 if it measures); "
             "`reversal`: prediction for (b, a) against the inverse of that for (a, b) (0 if "
             "consistent); `corr`: Pearson correlation of predicted and true rotation (axis-angle) "
             "and translation per axis (1 if it measures; - where the prediction does not vary); "
             "`slope`: predicted against true motion magnitude for pairs 1, 2 and 3 strides apart, "
             "least squares with intercept (1 if it measures, 0 if it predicts one motion for all).",
             "", "| method | data | " + " | ".join(c for c, _ in DIAGNOSTIC_COLUMNS) + " |",
             "|---|---|" + "---|" * len(DIAGNOSTIC_COLUMNS)]
    for m, s, d in sorted(rows, key=lambda row: row[1]):
        cells = []
        for _, key in DIAGNOSTIC_COLUMNS:
            if isinstance(key, tuple):
                cells.append("/".join(cell_text(mean_std(d.get(k))[0], 2) for k in key))
            else:
                cells.append(cell_text(mean_std(d.get(key))[0], 3))
        lines.append(f"| {m} | {s} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def sequence_figures(name: str, seq, cfg, pred: np.ndarray, ref: np.ndarray, scale: float, traj: np.ndarray,
                     group: int, stride: int, out: Path) -> None:
    """The figures of the sequence `name` in out/: depth_<name>.png (the prediction times scale),
    trajectory_<name>.png (traj against the reference poses of every stride-th frame, the first
    group of them) and cloud_<name>_{pred,ref}.ply (the middle frame)."""
    depth_figure(seq, cfg, pred, ref, scale, out / f"depth_{name}.png")
    trajectory_figure(traj, seq.poses[::stride], group, out / f"trajectory_{name}.png", stride)
    K = resize_intrinsics(seq.K, (seq.width, seq.height), (cfg.width, cfg.height))
    lens = seq.lens
    rays = None if lens.is_pinhole else lenses.radial_camera(
        seq.K, lens, (seq.width, seq.height), (cfg.width, cfg.height))["rays"]
    i = len(seq) // 2
    img = load_image(seq, i, "rgb", (cfg.width, cfg.height)).permute(1, 2, 0).numpy()
    write_point_cloud(out / f"cloud_{name}_pred.ply", pred[i] * scale, K, img, rays)
    write_point_cloud(out / f"cloud_{name}_ref.ply", ref[i], K, img, rays)


def depth_figure(seq, cfg, pred: np.ndarray, ref: np.ndarray, s: float, png: Path, rows: int = 4) -> None:
    """Fig. 4 style: for a few frames, input | reference | prediction scaled by s (the metrics'
    scale) | |error|."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    picks = np.linspace(0, len(pred) - 1, min(rows, len(pred))).astype(int)
    valid = ref > 0
    lo, hi = np.percentile(ref[valid], [1, 99])
    fig, axes = plt.subplots(len(picks), 4, figsize=(10, 2.0 * len(picks)), squeeze=False)
    for row, i in zip(axes, picks):
        img = load_image(seq, int(i), "rgb", (cfg.width, cfg.height)).permute(1, 2, 0).numpy()
        err = np.where(valid[i], np.abs(pred[i] * s - ref[i]), np.nan)
        for ax, data, title, kw in ((row[0], img, f"frame {i}", {}),
                                    (row[1], np.where(valid[i], ref[i], np.nan), "reference mm",
                                     dict(cmap="turbo_r", vmin=lo, vmax=hi)),
                                    (row[2], pred[i] * s, "prediction (scaled)",
                                     dict(cmap="turbo_r", vmin=lo, vmax=hi)),
                                    (row[3], err, "|error| mm", dict(cmap="magma", vmin=0, vmax=0.2 * hi))):
            im = ax.imshow(data, **kw)
            ax.set_title(title, fontsize=8)
            ax.axis("off")
            if kw:
                fig.colorbar(im, ax=ax, fraction=0.04)
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)


def trajectory_figure(pred: np.ndarray, ref: np.ndarray, group: int, png: Path, stride: int = 1) -> None:
    """Fig. 6 style: the first group's reference and Sim(3)-aligned predicted camera centres
    (poses of every stride-th frame)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from train.metrics import umeyama
    n = min(group, len(ref))
    a, b = pred[:n, :3, 3], ref[:n, :3, 3]
    s, R, t = umeyama(a, b, degenerate="minimal")
    aligned = (s * a @ R.T) + t
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.6))
    for ax, (i, j), lab in zip(axes, ((0, 1), (0, 2)), ("x-y", "x-z")):
        ax.plot(b[:, i], b[:, j], "k-", lw=1.5, label="reference")
        ax.plot(aligned[:, i], aligned[:, j], "r--", lw=1.2, label="prediction (aligned)")
        ax.set_title(f"{lab} (mm), frames 0-{(n - 1) * stride}" + (f" every {stride}" if stride > 1 else ""),
                     fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)


def write_point_cloud(path: Path, depth: np.ndarray, K: np.ndarray, rgb: np.ndarray,
                      rays: np.ndarray | None = None) -> None:
    """Fig. 5 style: one frame back-projected (camera frame, mm) as an ASCII PLY with colours:
    z-depth through the pinhole K, or, with ``rays`` (H, W, 3) unit rays of a wide-angle lens,
    range along them (endosim.lens.radial_camera)."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    keep = depth > 0
    if rays is not None:
        keep &= np.isfinite(rays).all(axis=-1)
        x, y, z = (rays[keep] * depth[keep][:, None]).T
    else:
        z = depth[keep]
        x = (u[keep] - K[0, 2]) / K[0, 0] * z
        y = (v[keep] - K[1, 2]) / K[1, 1] * z
    colours = (np.clip(rgb[keep], 0, 1) * 255).astype(np.uint8)
    header = ["ply", "format ascii 1.0", f"element vertex {len(z)}", "property float x",
              "property float y", "property float z", "property uchar red", "property uchar green",
              "property uchar blue", "end_header"]
    body = "\n".join(f"{a:.3f} {b:.3f} {c:.3f} {r} {g} {bl}" for a, b, c, (r, g, bl) in zip(x, y, z, colours))
    atomic_write_bytes(path, ("\n".join(header) + "\n" + body + "\n").encode())
