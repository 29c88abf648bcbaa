"""Depth scored by field angle on a wide-angle test sequence: what does the periphery add?

A network trained on the default 100-degree pinhole never sees a ray more than 50 degrees off
the axis (across the width; its corners reach ~57 degrees). On a fisheye sequence the depth
metrics are therefore also split by the angle theta of each pixel's ray from the optical axis:
`inner` (theta <= half_fov_deg, default 50) and `outer` (theta > half_fov_deg).

Both regions use the whole sequence's scale (the paper's one least-squares factor over every
pixel), so a network whose periphery is wrong pays for it in the centre too, as it would in use.
Two more readings of the inner cone, each with its own least-squares factor, show the centre on
its own terms:

- `inner_alone`: the prediction read as the test data's depth (range along the pixel's ray),
  scaled on the inner pixels alone (the fisheye cropped to the pinhole's cone);
- `inner_as_z`: the prediction read as z-depth, as a pinhole network was trained to give, and
  converted to range by range = z / cos(theta) (cos(theta) >= cos(50 deg) = 0.64 there), scaled
  on the inner pixels alone. A pinhole network is entitled to the better of the two readings.

Every region carries depth_groups (train.metrics) so that a multi-sequence test set pools its
pixels exactly (train.pooling.pooled_field_angle).
"""

from __future__ import annotations

import numpy as np

from endosim import lens as lenses
from train.cells import cell_text, mean_std
from train.metrics import depth_groups, depth_metrics

__all__ = [
    "DEFAULT_HALF_FOV_DEG", "REGIONS", "METRIC_KEYS", "ray_angles", "split_by_field_angle", "flat",
    "field_angle_markdown",
]

DEFAULT_HALF_FOV_DEG = 50.0          # the default pinhole's fov_deg (100, across the width) / 2
REGIONS = ("inner", "outer", "inner_alone", "inner_as_z")
REGION_TEXT = {"inner": "theta <= {h:g} deg, sequence scale", "outer": "theta > {h:g} deg, sequence scale",
               "inner_alone": "theta <= {h:g} deg, own scale", "inner_as_z": "theta <= {h:g} deg, read as z, own scale"}
METRIC_KEYS = ("a1", "a2", "a3", "rel_mean", "rel_median")


def ray_angles(seq, size: tuple[int, int]) -> np.ndarray | None:
    """(H', W') degrees between each pixel's ray and the optical axis at size (W', H') (NaN where
    a pixel has no ray), or None for a pinhole sequence (no split: every ray is within its own
    field of view)."""
    lens = seq.lens
    if lens.is_pinhole:
        return None
    rays = lenses.radial_camera(seq.K, lens, (seq.width, seq.height), size)["rays"]
    with np.errstate(invalid="ignore"):
        return np.degrees(np.arccos(np.clip(rays[..., 2], -1.0, 1.0)))


def _region(pred: np.ndarray, ref: np.ndarray, scale: float | None, group: int) -> dict:
    """Metrics and depth_groups of the pixels where ref > 0, or {"pixels": 0} without any."""
    valid = (ref > 0) & np.isfinite(pred) & (pred > 0)
    if not valid.any():
        return {"pixels": 0}
    m = depth_metrics(pred, ref, "sequence", scale)
    return {"pixels": int(valid.sum()), **m, "depth_groups": depth_groups(pred, ref, "sequence", group, scale)}


def split_by_field_angle(pred: np.ndarray, ref: np.ndarray, theta_deg: np.ndarray, scale: float,
                         half_fov_deg: float = DEFAULT_HALF_FOV_DEG, group: int = 150) -> dict:
    """pred, ref (N, H, W) (pred unscaled, ref mm, 0 = no surface), theta_deg (H, W) from
    ray_angles, scale the sequence's factor. Returns half_fov_deg and one entry per REGIONS
    (metrics, pixels, depth_groups; {"pixels": 0} for an empty region)."""
    pred = np.asarray(pred, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    theta = np.broadcast_to(theta_deg, ref.shape)
    inner = np.isfinite(theta) & (theta <= half_fov_deg)
    outer = np.isfinite(theta) & (theta > half_fov_deg)
    ref_in, ref_out = np.where(inner, ref, 0.0), np.where(outer, ref, 0.0)
    as_range = np.where(inner, pred / np.cos(np.radians(np.where(inner, theta, 0.0))), 0.0)
    return {"half_fov_deg": float(half_fov_deg),
            "inner": _region(pred, ref_in, scale, group), "outer": _region(pred, ref_out, scale, group),
            "inner_alone": _region(pred, ref_in, None, group), "inner_as_z": _region(as_range, ref_in, None, group)}


def flat(split: dict) -> dict:
    """{"half_fov_deg", "<region>_pixels", "<region>_<metric>"}: one level, for tables and for
    averaging over seeds; a missing metric (empty region) is NaN."""
    out = {"half_fov_deg": split["half_fov_deg"]}
    for r in REGIONS:
        out[f"{r}_pixels"] = split[r]["pixels"]
        out.update({f"{r}_{k}": split[r].get(k, float("nan")) for k in METRIC_KEYS})
    return out


def field_angle_markdown(runs: dict[str, dict]) -> str:
    """The split as a table, one row per method, data set and region holding `field_angle`
    (per sequence as evaluate writes it, or flat as pooled; values may be [mean, std])."""
    rows = []
    for m, r in runs.items():
        for s, entry in r["sequences"].items():
            fa = entry.get("field_angle")
            if fa:
                rows.append((m, s, flat(fa) if "inner" in fa else fa))
    if not rows:
        return ""
    lines = ["## Depth by field angle: what does the periphery add?", "",
             "On wide-angle test data only. theta is the angle of a pixel's ray from the optical axis; "
             "`inner` and `outer` share the sequence's scale; `own scale` fits the inner pixels alone; "
             "`read as z` takes the prediction as z-depth (range = z / cos theta), as a pinhole network "
             "was trained to give (docs/optics.md).", "",
             "| method | data | region | pixels | " + " | ".join(METRIC_KEYS) + " |",
             "|---|---|---|---|" + "---|" * len(METRIC_KEYS)]
    for m, s, f in sorted(rows, key=lambda row: row[1]):
        h = mean_std(f["half_fov_deg"])[0]
        for r in REGIONS:
            pixels = mean_std(f[f"{r}_pixels"])[0]
            cells = [cell_text(f.get(f"{r}_{k}")) for k in METRIC_KEYS]
            lines.append(f"| {m} | {s} | {REGION_TEXT[r].format(h=h)} | "
                         f"{'-' if pixels is None else f'{pixels:.0f}'} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
