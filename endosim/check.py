"""`endosim check SEQ`: does a sequence's ground truth agree with itself?

Three checks, each with a verdict ``consistent``, ``suspect (...)`` or ``inconsistent (...)``
and the numbers behind it. Any sequence with metric depth and poses can be checked: rendered,
imported or reconstructed, through a pinhole or a wide-angle lens. Conventions as everywhere
(endosim.format): OpenCV camera axes, the centre of pixel (u, v) at (u, v), poses
camera-to-world in mm, depth in mm (z-depth, or range along the pixel's ray for a "range"
sequence), 0 = none. "The camera" below is K with meta.json's lens model ("camera"; the
pinhole of K without one): every check back-projects and projects through it.

1. Photometric (``photometric``): frame t + g is warped into frame t through frame t's depth,
   the poses and the camera, for gaps g = 1, 2, 4, and the mean absolute difference of the
   gradients of log grey level (over pixels within 60 degrees of the axis, lit and seen in both
   frames and not hidden; the light that moves with the scope and the auto-exposure change the
   brightness between frames, smoothly or uniformly, and the log's gradient drops that) is
   compared with the same warp under perturbations of +-1 px (the sampling position), +-1
   degree (about each camera axis) and +-1 mm (along each axis), over the same pixels. Exact
   ground truth is a strict minimum: every perturbation raises the error.
2. Depth consistency (``depth``): the median disagreement between frames' depth maps through
   the poses and the camera (endosim.consistency, the check that decided the SimCol3D cam.txt
   reading), with the stored reading and with the usual misreadings: transposed rotations,
   inverted poses (world-to-camera stored), the principal point half a pixel off, fx and fy
   swapped, the focal length 5 % off, and range read as z-depth or z-depth as range. A
   misreading that agrees clearly better than the stored one names what is wrong with it.
3. RGB/depth alignment (``alignment``): the edges of the depth map against the edges of the
   image (gradient of log grey level), within 60 degrees of the axis and away from unlit
   pixels: the shift of the depth map, in px, that maximises their correlation. Aligned data
   peak at (0, 0). The depth's edges are those of the shading it predicts under a light at the
   camera (|n . l| / r^2, as an endoscope lights the wall); the raw gradient of log depth peaks
   1-2 px off on spotlit renders because the light's fall-off is smooth and broad. A sequence
   endosim rendered flat-lit has no shading: its image is the albedo, whose edges do not follow
   the depth's (exact flat-lit renders peaked at the window's edge for three seeds of four), so
   it is not checked.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from endosim import EndosimError, format as fmt
from endosim.atomic import atomic_path, atomic_write_bytes
from endosim.channels import Camera, bilinear
from endosim.consistency import pair_disagreement
from endosim.outputs import claim_file
from endosim.rotations import relative_pose, rigid_inverse

__all__ = [
    "CHECKS", "Verdict", "log_grey", "lit", "within_field", "warp_error_map", "pair_images", "warp_error",
    "perturbations", "frame_pairs", "photometric_check", "readings", "disagreement", "depth_check", "headlight_shading",
    "edge_vectors", "is_flat_lit", "alignment_scores", "spread_frames", "alignment_check", "unmet_needs",
    "depth_coverage", "load_checkable", "check_sequence", "failed_checks", "report_text", "figure", "refuse_existing",
    "write_report",
]

GAPS = (1, 2, 4)
MAX_PAIRS = 6                      # pairs per gap, evenly spread over the sequence
OCCLUSION_TOL = 0.02               # relative depth agreement for a pixel to count as seen in both
UNLIT = 20 / 255                   # grey level at or below which a pixel is unlit (black, or too dark to compare)
LOG_FLOOR = 0.02                   # log(grey + LOG_FLOOR): finite at black, dark pixels' noise damped
FIELD_DEG = 60.0                   # images are compared within this angle of the optical axis (within_field)
# Photometric: a perturbation that lowers the error by more than this share is a finding; one
# within it (a tie) makes the check suspect.
PHOTO_MARGIN = 0.02
# Depth: a misreading is preferred when it lowers the median disagreement by this factor; within
# (PREFER, 1) it is suspect. A disagreement above DEPTH_REL_SUSPECT of the median depth without a
# preferred misreading is suspect too (something no listed reading explains).
PREFER = 0.8
TIE = 0.95           # closer than this is a tie (a half-pixel shift is invisible under small motion)
DEPTH_REL_SUSPECT = 0.01
FOCAL_OFF = 0.05
# Alignment: the search window (px) and the offsets (px, length) that are suspect / inconsistent.
ALIGN_RADIUS = 3
# Exact spotlit renders peak within 0.3 px (pinhole and 160-degree fisheye, 64 x 64 and 96 x 80), and a
# planted 2 px shift is found to 0.1 px (pinhole), 0.45 px (fisheye) (docs/check.md).
ALIGN_SUSPECT_PX = 0.5
ALIGN_INCONSISTENT_PX = 1.0
# Depth that covers less of the frame than this share (median over a few frames) is sparse, as an
# SfM point reference's (0.3-1.3 % of the pixels, docs/sfm.md; dense references and renders: 70-100 %):
# too few pixels for a warp, a comparison between frames or an edge map.
MIN_DEPTH_COVERAGE = 0.05


@dataclass
class Verdict:
    """One check's outcome: status is consistent, suspect or inconsistent (or "not checked",
    when the ground truth does not allow it); why says which numbers decided it (empty when
    consistent)."""
    status: str
    why: str = ""

    def text(self) -> str:
        return self.status if not self.why else f"{self.status} ({self.why})"


# ---- shared geometry ------------------------------------------------------------------------

def log_grey(rgb: np.ndarray) -> np.ndarray:
    """(H, W) log of the grey level (channel mean, 0-1) plus LOG_FLOOR."""
    return np.log(rgb.astype(np.float64).mean(axis=2) / 255.0 + LOG_FLOOR)


def lit(rgb: np.ndarray) -> np.ndarray:
    """(H, W) pixels more than 2 px from any unlit one (grey at or below UNLIT): black borders,
    lens masks and the dark beyond the light's cone are left out, and so are their rims."""
    from scipy import ndimage  # here: the foundation imports only numpy and Pillow at module level
    return ndimage.binary_erosion(rgb.astype(np.float64).mean(axis=2) / 255.0 > UNLIT, iterations=2,
                                  border_value=1)


def within_field(camera: Camera, size: tuple[int, int]) -> np.ndarray:
    """(H, W) pixels of a (W, H) image whose ray is within FIELD_DEG of the optical axis (all of
    a 100-degree pinhole's). Beyond it a wide lens sees the wall at grazing angles, where the
    scope's light falls off (its beam is narrower than the lens) and a light at the camera, the
    model of both the warp's brightness constancy and the alignment's shading, stops holding:
    on exact 160-degree renders the periphery moved the alignment's peak by up to 1.7 px and
    made a 1 mm perturbation lower the warp error (docs/check.md)."""
    with np.errstate(invalid="ignore"):
        return camera.rays(size)[..., 2] >= np.cos(np.radians(FIELD_DEG))


def _with_neighbours(ok: np.ndarray) -> np.ndarray:
    """ok where the pixel and its four neighbours are (a central difference's support)."""
    out = np.zeros_like(ok)
    out[1:-1, 1:-1] = ok[1:-1, 1:-1] & ok[:-2, 1:-1] & ok[2:, 1:-1] & ok[1:-1, :-2] & ok[1:-1, 2:]
    return out


def warp_error_map(rgb_t, rgb_s, depth_t, depth_s, T_s_t, camera: Camera, shift=(0.0, 0.0),
                   pixels: np.ndarray | None = None, images: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) per-pixel |d/du log grey| + |d/dv log grey| between frame t and frame s warped into
    t (gradients per pixel, the log of the grey level plus LOG_FLOOR), and the (H, W) mask of the
    pixels it holds: those of t that land inside s, where the camera has a pixel for them, with
    their four neighbours, and, unless `pixels` is given, within the field of t
    (:func:`within_field`), lit in both frames (:func:`lit`) and not hidden in s (their depth,
    of the camera's kind, within OCCLUSION_TOL of s's). With `pixels` (the mask of the unperturbed warp)
    that set replaces the field, lighting and hiding tests, so that a perturbed pose is scored on
    the unperturbed warp's pixels (less those it moves out of s) rather than on those it happens
    to keep. shift (du, dv) moves every sampling position (the +-1 px perturbation). images:
    :func:`pair_images` of the two frames, when the caller warps the same pair many times.

    Gradients of log grey, not intensities: the endoscope's light moves with it, so the wall
    brightens and darkens between frames (1 / r^2, the angle to the light) and auto-exposure
    scales whole frames; both are smooth or constant over the image, and the log's gradient
    drops them, while texture and fold edges, which a wrong pose misplaces, stay."""
    h, w = depth_t.shape
    X = camera.points(depth_t) @ T_s_t[:3, :3].T + T_s_t[:3, 3]
    z = camera.depth_of(X)
    uv = camera.project(X)                                 # NaN: no depth, or no pixel of s for it
    us, vs = uv[..., 0] + shift[0], uv[..., 1] + shift[1]
    with np.errstate(invalid="ignore"):
        ok = (us >= 0) & (us <= w - 1) & (vs >= 0) & (vs <= h - 1)
    us, vs = np.where(ok, us, 0.0), np.where(ok, vs, 0.0)
    if pixels is None:
        seen = bilinear(depth_s.astype(np.float64), us, vs)[0]
        ok &= np.abs(seen - z) < OCCLUSION_TOL * np.maximum(z, 1e-6)
        ok &= within_field(camera, (w, h)) & lit(rgb_t)
        ok &= np.logical_and.reduce(bilinear(lit(rgb_s), us, vs)[1])     # all four pixels around lit
        ok = _with_neighbours(ok)
    else:
        ok = _with_neighbours(ok) & pixels
    log_s, (gv_t, gu_t) = images if images is not None else pair_images(rgb_t, rgb_s)
    gv_s, gu_s = np.gradient(bilinear(log_s, us, vs)[0])
    return np.abs(gu_s - gu_t) + np.abs(gv_s - gv_t), ok


def pair_images(rgb_t, rgb_s) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """(log grey of s, its gradients (d/dv, d/du) of t): what every warp of the pair reuses."""
    return log_grey(rgb_s), tuple(np.gradient(log_grey(rgb_t)))


def warp_error(rgb_t, rgb_s, depth_t, depth_s, T_s_t, camera: Camera, shift=(0.0, 0.0),
               pixels: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """The mean of :func:`warp_error_map` over its pixels (NaN without any), and their mask."""
    err, ok = warp_error_map(rgb_t, rgb_s, depth_t, depth_s, T_s_t, camera, shift, pixels)
    return (float(err[ok].mean()) if ok.any() else float("nan")), ok


def _rotation(axis: int, degrees: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    i, j = [k for k in range(3) if k != axis]
    T[i, i], T[i, j], T[j, i], T[j, j] = c, -s, s, c
    return T


def _translation(axis: int, mm: float) -> np.ndarray:
    T = np.eye(4)
    T[axis, 3] = mm
    return T


def perturbations() -> dict[str, tuple[np.ndarray, tuple[float, float]]]:
    """name -> (4x4 applied in the source camera, pixel shift): +-1 px in u and v, +-1 degree
    about x, y, z, +-1 mm along x, y, z."""
    out = {}
    for sign in (1, -1):
        for k, ax in enumerate("uv"):
            out[f"{sign:+d} px {ax}"] = (np.eye(4), (float(sign), 0.0) if k == 0 else (0.0, float(sign)))
    for sign in (1, -1):
        for k, ax in enumerate("xyz"):
            out[f"{sign:+d} deg {ax}"] = (_rotation(k, sign * 1.0), (0.0, 0.0))
    for sign in (1, -1):
        for k, ax in enumerate("xyz"):
            out[f"{sign:+d} mm {ax}"] = (_translation(k, sign * 1.0), (0.0, 0.0))
    return out


def frame_pairs(n: int, gap: int, max_pairs: int = MAX_PAIRS) -> list[tuple[int, int]]:
    """Up to max_pairs pairs (t, t + gap), t spread evenly over the sequence."""
    if n <= gap:
        return []
    starts = np.unique(np.linspace(0, n - 1 - gap, min(max_pairs, n - gap)).round().astype(int))
    return [(int(t), int(t) + gap) for t in starts]


# ---- 1. photometric -------------------------------------------------------------------------

def photometric_check(seq, gaps=GAPS, max_pairs: int = MAX_PAIRS) -> dict:
    """Per gap: the warp error at the true depth and pose, under each perturbation, the ratio of
    the two over the perturbed warp's pixels (true / perturbed: above 1, the perturbation lowers
    the error), and the verdict (see the module docstring)."""
    cases = perturbations()
    camera = Camera.of(seq)
    per_gap = {}
    findings, ties = [], []
    for g in gaps:
        pairs = frame_pairs(len(seq), g, max_pairs)
        if not pairs:
            continue
        errs = {name: [] for name in ("true", *cases)}
        sums = {name: np.zeros(2) for name in cases}        # (true, perturbed) over the perturbed pixels
        for t, s in pairs:
            rgb_t, rgb_s, d_t, d_s = seq.rgb(t), seq.rgb(s), seq.depth(t), seq.depth(s)
            T = relative_pose(seq.poses[s], seq.poses[t])
            images = pair_images(rgb_t, rgb_s)
            true, seen = warp_error_map(rgb_t, rgb_s, d_t, d_s, T, camera, images=images)
            errs["true"].append(true[seen].mean() if seen.any() else np.nan)
            for name, (D, shift) in cases.items():
                err, used = warp_error_map(rgb_t, rgb_s, d_t, d_s, D @ T, camera, shift, pixels=seen, images=images)
                errs[name].append(err[used].mean() if used.any() else np.nan)
                sums[name] += (true[used].sum(), err[used].sum())
        mean = {k: float(np.nanmean(v)) if np.isfinite(v).any() else float("nan") for k, v in errs.items()}
        ratio = {k: float(a / b) if b > 0 else float("nan") for k, (a, b) in sums.items()}
        best = max(cases, key=lambda k: ratio[k] if np.isfinite(ratio[k]) else -np.inf)
        per_gap[g] = {"pairs": pairs, "true": mean["true"], "perturbed": {k: mean[k] for k in cases},
                      "true_over_perturbed": ratio, "best_perturbation": best}
        r = ratio[best]
        if r > 1 + PHOTO_MARGIN:
            findings.append(f"{best} lowers the warp error by {100 * (1 - 1 / r):.0f} % at gap {g}")
        elif r > 1 - PHOTO_MARGIN:
            ties.append(f"{best} gives about the same warp error at gap {g} ({100 * (1 / r - 1):+.1f} %)")
    if not per_gap:
        raise EndosimError(f"{seq.path}: {len(seq)} frames give no pair {min(gaps)} apart; nothing to warp")
    if findings:
        verdict = Verdict("inconsistent", "; ".join(findings))
    elif ties:
        verdict = Verdict("suspect", "; ".join(ties))
    else:
        margin = min(1 / d["true_over_perturbed"][d["best_perturbation"]] for d in per_gap.values())
        verdict = Verdict("consistent", f"every perturbation raises the error, the least by "
                                        f"{100 * (margin - 1):.0f} %")
    return {"gaps": per_gap, "verdict": verdict}


# ---- 2. depth consistency -------------------------------------------------------------------

def readings(camera: Camera) -> dict[str, tuple[Camera, str]]:
    """The alternatives to the stored reading: name -> (camera, pose rule). Pose rules: "stored",
    "transposed" (each rotation transposed, translation kept), "inverse" (each pose inverted).
    The camera is the stored one with another K, or, for the reading of the other depth kind,
    its depth read as that kind (range read as z-depth, the classic "ray length for z" fault, or
    z read as range). A reading equal to the stored one (fx and fy swapped when fx = fy) is left out."""
    K = camera.K

    def with_(**kw):
        k = K.copy()
        for key, val in kw.items():
            k[{"fx": (0, 0), "fy": (1, 1), "cx": (0, 2), "cy": (1, 2)}[key]] = val
        return dataclasses.replace(camera, K=k)
    out = {"transposed pose": (camera, "transposed"), "inverse pose": (camera, "inverse"),
           "centre +0.5 px": (with_(cx=K[0, 2] + 0.5, cy=K[1, 2] + 0.5), "stored"),
           "centre -0.5 px": (with_(cx=K[0, 2] - 0.5, cy=K[1, 2] - 0.5), "stored")}
    if K[0, 0] != K[1, 1]:
        out["fx, fy swapped"] = (with_(fx=K[1, 1], fy=K[0, 0]), "stored")
    for f in (1 - FOCAL_OFF, 1 + FOCAL_OFF):
        out[f"focal x {f:.2f}"] = (with_(fx=K[0, 0] * f, fy=K[1, 1] * f), "stored")
    other = fmt.DEPTH_KIND_RANGE if camera.depth_kind == fmt.DEPTH_KIND_Z else fmt.DEPTH_KIND_Z
    out[f"depth read as {other}"] = (dataclasses.replace(camera, depth_kind=other), "stored")
    return out


def _posed(P: np.ndarray, rule: str) -> np.ndarray:
    if rule == "transposed":
        Q = P.copy()
        Q[:3, :3] = P[:3, :3].T
        return Q
    if rule == "inverse":
        return rigid_inverse(P)
    return P


def disagreement(seq, pairs, camera: Camera, rule: str = "stored", depths=None) -> tuple[float, float]:
    """(median |depth disagreement| mm, the same / median depth) over the pairs, both ways round,
    read through the camera (the sequence's own, or a misreading of it: readings)."""
    depths = depths if depths is not None else {}

    def depth(k):
        if k not in depths:                    # each map read once for all readings
            depths[k] = seq.depth(k)
        return depths[k]
    errs, zs = [], []
    for a, b in pairs:
        for i, j in ((a, b), (b, a)):
            da, db = depth(i), depth(j)
            errs.append(pair_disagreement(da, db, _posed(seq.poses[i], rule), _posed(seq.poses[j], rule), camera))
            zs.append(da[da > 0])
    e = np.concatenate(errs) if errs else np.zeros(0)
    if e.size < 100:
        return float("nan"), float("nan")
    med = float(np.median(e))
    return med, med / float(np.median(np.concatenate(zs)))


def depth_check(seq, gaps=GAPS, max_pairs: int = MAX_PAIRS) -> dict:
    pairs = [p for g in gaps for p in frame_pairs(len(seq), g, max_pairs)]
    cache: dict = {}
    camera = Camera.of(seq)
    stored, rel = disagreement(seq, pairs, camera, depths=cache)
    if not np.isfinite(stored):
        raise EndosimError(f"{seq.path}: the frame pairs {pairs} see too little common surface to compare depth")
    alts = {name: disagreement(seq, pairs, cam, rule, cache)[0] for name, (cam, rule) in readings(camera).items()}
    finite = {k: v for k, v in alts.items() if np.isfinite(v)}
    best = min(finite, key=finite.get) if finite else None
    if best is not None and finite[best] < PREFER * stored:
        verdict = Verdict("inconsistent", f"prefers {best}: {finite[best]:.3f} mm against {stored:.3f} mm stored")
    elif best is not None and finite[best] < TIE * stored:
        verdict = Verdict("suspect", f"{best} agrees about as well: {finite[best]:.3f} mm against {stored:.3f} mm")
    elif rel > DEPTH_REL_SUSPECT:
        verdict = Verdict("suspect", f"median disagreement {stored:.3f} mm, {100 * rel:.1f} % of the depth, "
                                     "which no listed misreading explains")
    else:
        verdict = Verdict("consistent", f"median disagreement {stored:.3f} mm ({100 * rel:.2f} % of the depth); "
                                        f"the best misreading, {best}, gives {finite[best]:.3f} mm" if best else
                          f"median disagreement {stored:.3f} mm")
    return {"pairs": pairs, "stored_mm": stored, "stored_rel": rel, "readings_mm": alts, "preferred": best,
            "verdict": verdict}


# ---- 3. RGB / depth alignment ---------------------------------------------------------------

def headlight_shading(depth: np.ndarray, camera: Camera) -> np.ndarray:
    """log of the shading a light at the camera gives a diffuse surface of this depth map:
    |n . l| / r^2 per pixel (n the surface normal from the back-projected depth, l the direction
    to the camera, r the distance). Its edges are where the depth's geometry shows in an image
    lit from the endoscope: folds, rims, the falling off into the lumen. NaN where the camera
    has no ray or there is no depth."""
    X = camera.points(depth)
    dX_v, dX_u = np.gradient(X, axis=(0, 1))
    n = np.cross(dX_u, dX_v)
    n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-12
    r = np.linalg.norm(X, axis=-1)
    cos = np.abs(np.sum(n * X, axis=-1)) / np.maximum(r, 1e-9)
    return np.log(np.clip(cos, 1e-3, None) / np.maximum(r, 1e-9) ** 2)


def edge_vectors(rgb: np.ndarray, depth: np.ndarray, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(image edges, depth edges), each (2, H, W): the gradients (x, y) of log grey level and of
    the depth's headlight shading (headlight_shading); both free of any scale of brightness or
    depth. The depth's is 0 within 2 px of a pixel without depth (or without a ray of the
    camera), so the border of the seen surface is no edge; the image's is 0 within 2 px of an
    unlit pixel (black: the scope's border or lens mask, or beyond the light's cone), whose rim
    is no edge of the depth; both are 0 beyond the field (within_field)."""
    grey = rgb.astype(np.float64).mean(axis=2) / 255.0 + 1e-3        # +1e-3: black stays finite
    z = headlight_shading(np.where(depth > 0, depth, 1.0), camera)
    valid = (depth > 0) & np.isfinite(z)
    z = np.where(valid, z, 0.0)
    gy_i, gx_i = np.gradient(np.log(grey))
    gy_d, gx_d = np.gradient(z)
    field = within_field(camera, depth.shape[::-1])
    shown = lit(rgb) & field
    from scipy import ndimage
    near = ndimage.binary_erosion(valid, iterations=2, border_value=1) & field
    return (np.stack([np.where(shown, gx_i, 0.0), np.where(shown, gy_i, 0.0)]),
            np.stack([np.where(near, gx_d, 0.0), np.where(near, gy_d, 0.0)]))


def is_flat_lit(seq) -> bool:
    """A sequence endosim rendered flat-lit (meta.json light mode "flat": the wall shows its albedo only)."""
    light = seq.meta.get("light") or {}
    return isinstance(light, dict) and light.get("mode") == "flat"


def alignment_scores(seq, frames, radius: int = ALIGN_RADIUS) -> np.ndarray:
    """(2r+1, 2r+1) agreement of image edges with the depth edges moved by (dx, dy) (columns
    dx, rows dy, both -r..r): per frame |sum of dot products| / (norms), the normalised
    correlation of the two gradient fields, averaged over frames. Its sign is dropped because
    it depends on the lighting (a spotlight darkens with depth, a lit fold brightens)."""
    scores = np.zeros((2 * radius + 1, 2 * radius + 1))
    r = radius
    camera = Camera.of(seq)
    for i in frames:
        e_i, e_d = edge_vectors(seq.rgb(i), seq.depth(i), camera)
        h, w = e_i.shape[1:]
        a = e_i[:, r:h - r, r:w - r]
        for dy in range(-r, r + 1):
            for dx in range(-r, r + 1):
                # depth moved by (dx, dy): depth pixel (u - dx, v - dy) is compared at (u, v)
                b = e_d[:, r - dy:h - r - dy, r - dx:w - r - dx]
                den = np.sqrt(np.sum(a * a) * np.sum(b * b))
                scores[dy + r, dx + r] += abs(float(np.sum(a * b))) / den if den > 0 else 0.0
    return scores / max(len(frames), 1)


def _refine(c_minus: float, c0: float, c_plus: float) -> float:
    """Sub-pixel peak of a parabola through three equally spaced values (0 if flat)."""
    den = c_minus - 2 * c0 + c_plus
    return 0.0 if den >= 0 else float(np.clip(0.5 * (c_minus - c_plus) / den, -0.5, 0.5))


def spread_frames(n: int, frames: int) -> list[int]:
    """Up to `frames` frame indices evenly spread over 0 .. n-1, first and last included."""
    return np.unique(np.linspace(0, n - 1, min(frames, n)).round().astype(int)).tolist()


def alignment_check(seq, frames: int = 6, radius: int = ALIGN_RADIUS) -> dict:
    picks = spread_frames(len(seq), frames)
    scores = alignment_scores(seq, picks, radius)
    iy, ix = np.unravel_index(int(np.argmax(scores)), scores.shape)
    dx, dy = float(ix - radius), float(iy - radius)
    if 0 < ix < 2 * radius:
        dx += _refine(scores[iy, ix - 1], scores[iy, ix], scores[iy, ix + 1])
    if 0 < iy < 2 * radius:
        dy += _refine(scores[iy - 1, ix], scores[iy, ix], scores[iy + 1, ix])
    dx, dy = 0.0 - dx, 0.0 - dy      # the best move of the depth undoes its offset from the image
    peak, at_zero = float(scores[iy, ix]), float(scores[radius, radius])
    offset = float(np.hypot(dx, dy))
    numbers = (f"edge correlation {peak:.3f} at ({dx:+.1f}, {dy:+.1f}) px, "
               f"{at_zero:.3f} at (0, 0)")
    if offset >= ALIGN_INCONSISTENT_PX:
        verdict = Verdict("inconsistent", f"depth is offset from the image by ({dx:+.1f}, {dy:+.1f}) px: {numbers}")
    elif offset >= ALIGN_SUSPECT_PX:
        verdict = Verdict("suspect", f"depth may be offset by ({dx:+.1f}, {dy:+.1f}) px: {numbers}")
    elif peak <= 0:
        verdict = Verdict("suspect", f"depth and image edges do not agree at any offset: {numbers}")
    else:
        verdict = Verdict("consistent", numbers)
    return {"frames": picks, "offset_px": [dx, dy], "peak": peak, "at_zero": at_zero,
            "scores": scores.tolist(), "radius": radius, "verdict": verdict}


# ---- the whole check ------------------------------------------------------------------------

CHECKS = ("photometric", "depth", "alignment")
NOT_CHECKED = "not checked"


def unmet_needs(seq: fmt.Sequence) -> dict[str, str]:
    """{check: why it cannot run} for the checks this sequence's ground truth does not allow.
    The warp and the depth consistency perturb and compare in mm between posed frames; the
    RGB/depth alignment compares gradients of headlight shading, which no depth scale changes,
    so it also runs on relative depth and on sequences without poses (e.g. Hamlyn's stereo
    depth), but not on a flat-lit render, whose image holds no shading."""
    between_frames = []
    if not seq.has_poses:
        between_frames.append("no poses (meta.json \"poses\": \"none\")")
    if seq.depth_unit != fmt.DEPTH_UNIT_MM:
        between_frames.append(f"depth is '{seq.depth_unit}', not mm")
    if len(seq) < 2:
        between_frames.append(f"{len(seq)} frame, at least 2 needed")
    why = "; ".join(between_frames)
    unmet = {"photometric": why, "depth": why} if why else {}
    if is_flat_lit(seq):
        unmet["alignment"] = ("flat-lit (meta.json light mode \"flat\"): the image is the albedo, "
                              "whose edges do not follow the depth's")
    coverage = depth_coverage(seq)
    if coverage < MIN_DEPTH_COVERAGE:
        sparse = (f"sparse depth: {100 * coverage:.2g} % of the pixels have one (median of a few frames; "
                  f"the checks need {100 * MIN_DEPTH_COVERAGE:g} %), as an SfM point reference's "
                  "(`endosim sfm --depth dense` makes a dense one)")
        unmet = {name: "; ".join(filter(None, (unmet.get(name), sparse))) for name in CHECKS}
    return unmet


def depth_coverage(seq: fmt.Sequence, frames: int = 6) -> float:
    """The median share of pixels with depth (> 0) over `frames` frames spread along the sequence."""
    return float(np.median([np.mean(seq.depth(k) > 0) for k in spread_frames(len(seq), frames)]))


def load_checkable(path) -> fmt.Sequence:
    """The sequence, or a one-line error when it has nothing to check against (no depth)."""
    seq = fmt.read_sequence(path)
    if not seq.has_depth:
        raise EndosimError(f"{seq.path}: has no ground-truth depth (meta.json \"depth\": \"none\"); "
                           "nothing to check")
    return seq


def check_sequence(path, gaps=GAPS, max_pairs: int = MAX_PAIRS) -> dict:
    """Every check the sequence's ground truth allows: {"sequence", "photometric", "depth",
    "alignment"}, each check with its numbers and a Verdict; a check that cannot run
    (:func:`unmet_needs`) is only {"verdict": Verdict("not checked", why)}."""
    seq = load_checkable(path)
    unmet = unmet_needs(seq)
    run = {"photometric": lambda: photometric_check(seq, gaps, max_pairs),
           "depth": lambda: depth_check(seq, gaps, max_pairs), "alignment": lambda: alignment_check(seq)}
    result = {"sequence": str(seq.path), "frames": len(seq), "size": [seq.width, seq.height]}
    for name in CHECKS:
        result[name] = {"verdict": Verdict(NOT_CHECKED, unmet[name])} if name in unmet else run[name]()
    return result


def failed_checks(result: dict) -> list[str]:
    """The checks that are not consistent, with their status, e.g. "depth (not checked)": what
    --strict refuses (every check must have run and be consistent, as its help says)."""
    return [f"{k} ({result[k]['verdict'].status})" for k in CHECKS if result[k]["verdict"].status != "consistent"]


def report_text(result: dict) -> str:
    """The report: one verdict line per check, then the numbers."""
    lines = [f"{result['sequence']}: {result['frames']} frames {result['size'][0]}x{result['size'][1]}"]
    for name in CHECKS:
        lines.append(f"  {name:12s} {result[name]['verdict'].text()}")
    if "gaps" in result["photometric"]:
        lines.append("  warp error (mean |grad log I_t - grad log warped I_t+g|, per px):")
        for g, d in result["photometric"]["gaps"].items():
            best = d["best_perturbation"]
            lines.append(f"    gap {g}: true {d['true']:.4f}; least perturbed {d['perturbed'][best]:.4f} ({best}, "
                         f"{100 * (1 / d['true_over_perturbed'][best] - 1):+.0f} % over the same pixels)")
    dep = result["depth"]
    if "stored_mm" in dep:
        lines.append(f"  depth disagreement (median mm): stored {dep['stored_mm']:.3f}; "
                     + ", ".join(f"{k} {v:.3f}" for k, v in dep["readings_mm"].items()))
    return "\n".join(lines)


def _jsonable(result: dict) -> dict:
    def clean(x):
        if isinstance(x, Verdict):
            return {"status": x.status, "why": x.why, "text": x.text()}
        if isinstance(x, dict):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        if isinstance(x, float) and not np.isfinite(x):
            return None
        return x
    return clean(result)


def figure(result: dict, png: Path) -> None:
    """Three panels: warp error per gap (true against each perturbation), depth disagreement per
    reading, and the edge correlation over depth offsets."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for ax, name in zip(axes, CHECKS):
        if result[name]["verdict"].status == NOT_CHECKED:
            ax.text(0.5, 0.5, f"{name}: {result[name]['verdict'].text()}", ha="center", va="center",
                    wrap=True, fontsize=9, transform=ax.transAxes)
            ax.set_axis_off()
    for ax, name, panel in zip(axes, CHECKS, (_photometric_panel, _depth_panel, _alignment_panel)):
        if result[name]["verdict"].status != NOT_CHECKED:
            panel(ax, result[name])
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)


def _photometric_panel(ax, check: dict) -> None:
    photo = check["gaps"]
    names = list(next(iter(photo.values()))["perturbed"])
    for k, (g, d) in enumerate(photo.items()):
        ax.plot(range(len(names)), [d["perturbed"][n] for n in names], "o-", ms=3, label=f"gap {g} perturbed")
        ax.axhline(d["true"], color=f"C{k}", ls="--", lw=1)
    ax.set_xticks(range(len(names)), names, rotation=90, fontsize=7)
    ax.set_ylabel("warp error (dashed: true)")
    ax.set_title("photometric: " + check["verdict"].status, fontsize=9)
    ax.legend(fontsize=7)


def _depth_panel(ax, dep: dict) -> None:
    labels = ["stored", *dep["readings_mm"]]
    values = [dep["stored_mm"], *dep["readings_mm"].values()]
    ax.barh(range(len(labels)), [v if np.isfinite(v) else 0 for v in values],
            color=["k"] + ["C1"] * (len(labels) - 1))
    ax.set_yticks(range(len(labels)), labels, fontsize=7)
    ax.set_xlabel("median depth disagreement (mm)")
    ax.set_title("depth: " + dep["verdict"].status, fontsize=9)


def _alignment_panel(ax, al: dict) -> None:
    r = al["radius"]
    im = ax.imshow(np.array(al["scores"]), extent=(-r - 0.5, r + 0.5, r + 0.5, -r - 0.5), cmap="viridis")
    ax.plot(-al["offset_px"][0], -al["offset_px"][1], "r+", ms=12)
    ax.set_xlabel("depth moved by x (px)")
    ax.set_ylabel("depth moved by y (px)")
    ax.set_title("alignment: " + al["verdict"].status, fontsize=9)
    ax.figure.colorbar(im, ax=ax, fraction=0.045)


REPORT_FILES = ("check.json", "check.txt", "check.png")


def refuse_existing(out: Path, overwrite: bool) -> None:
    """A one-line error when out is no folder, or holds a report and overwrite is not given."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise EndosimError(f"{out}: exists and is not a folder")
    for name in REPORT_FILES:          # the rule every command's outputs follow (endosim.outputs)
        claim_file(out / name, overwrite, flag="--out")


def write_report(result: dict, out: Path, overwrite: bool = False) -> list[Path]:
    """out/check.json, check.txt and check.png; existing ones are replaced only with overwrite."""
    import json
    out = Path(out)
    refuse_existing(out, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "check.json", json.dumps(_jsonable(result), indent=2).encode())
    atomic_write_bytes(out / "check.txt", (report_text(result) + "\n").encode())
    figure(result, out / "check.png")
    return [out / f for f in REPORT_FILES]
