"""Loss primitives of the paper (Sections II-B and II-C), as plain torch functions.

Equation references are to the paper (Widya et al., "Learning-Based Depth and Pose
Estimation for Monocular Endoscope with Loss Generalization"): pe (eq. 1), the minimum
reprojection L_p (eq. 3), the automask mu (eq. 4), the edge-aware smoothness L_s (eq. 5), the
inverse-depth supervision L_dt (eqs. 7a-7c and 8) and the pose supervision L_pose (eq. 9).
SSIM, the photometric error, the minimum reprojection, the automask and the mean-normalised
smoothness follow monodepth2 (Godard et al., ICCV 2019); the code here is written from the
formulas.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from train.geometry import camera_of, mat_to_pose_vec, warp
from train.lighting import Compensation, compensate
from train.memo import Memo
from train.methods import METHODS
from train.networks import disp_to_depth

__all__ = [
    "masked_mean", "box_mean", "ssim", "photometric_error", "min_reprojection", "automask", "identity_error",
    "smoothness", "inverse_depth_loss", "pose_loss", "pose_loss_parts", "METHODS", "LOSSES", "LossWeights",
    "PhotometricTerm", "photometric_term", "method_loss", "SOURCES", "LossInputs", "self_loss", "direct_loss",
    "generalized_loss",
]


def masked_mean(x: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean of x over the entries where mask is true -> scalar.

    Args:
        x: any shape.
        mask: bool or 0/1 float, broadcastable to x (e.g. (B, 1, H, W) for (B, C, H, W)).
            None averages everything.
    Returns:
        scalar; 0 when the mask selects nothing. Masked-out entries never enter the sum, so
        inf or NaN there (e.g. 1/0 disparity) does not poison the result or its gradient.
    """
    if mask is None:
        return x.mean()
    m = mask.bool().expand_as(x)
    return torch.where(m, x, torch.zeros_like(x)).sum() / m.sum().clamp(min=1)


def box_mean(t: torch.Tensor) -> torch.Tensor:
    """Mean of every 3x3 window, (B, C, H, W) -> (B, C, H - 2, W - 2): avg_pool2d(t, 3, stride=1)
    up to float32 rounding, as sums of shifted slices, rows then columns. Forward and backward
    take a third of avg_pool2d's time on the CPU (docs/benchmarks.md, "Training speed")."""
    rows = t[..., :, :-2] + t[..., :, 1:-1] + t[..., :, 2:]
    return (rows[..., :-2, :] + rows[..., 1:-1, :] + rows[..., 2:, :]) / 9


def ssim(x: torch.Tensor, y: torch.Tensor, c1: float = 0.01 ** 2, c2: float = 0.03 ** 2
         ) -> torch.Tensor:
    """SSIM index map with a 3x3 mean window over reflection-padded inputs (as monodepth2).

    ``SSIM = (2 mu_x mu_y + c1)(2 s_xy + c2) / ((mu_x^2 + mu_y^2 + c1)(s_x^2 + s_y^2 + c2))``
    (Wang et al. 2004) with local means and (biased) variances over each 3x3 window. c1, c2 are
    the usual (0.01 L)^2, (0.03 L)^2 for intensities of range L = 1.

    Args:
        x, y: (B, C, H, W).
    Returns:
        (B, C, H, W) the SSIM *index*, in [-1, 1], 1 where the windows agree. A loss uses
        ``clamp((1 - ssim) / 2, 0, 1)`` (see photometric_error).
    """
    pad = lambda t: F.pad(t, (1, 1, 1, 1), mode="reflect")   # noqa: E731
    x, y = pad(x), pad(y)
    mu_x, mu_y = box_mean(x), box_mean(y)
    var_x = box_mean(x * x) - mu_x ** 2
    var_y = box_mean(y * y) - mu_y ** 2
    cov_xy = box_mean(x * y) - mu_x * mu_y
    num = (2 * mu_x * mu_y + c1) * (2 * cov_xy + c2)
    den = (mu_x ** 2 + mu_y ** 2 + c1) * (var_x + var_y + c2)
    return num / den


def photometric_error(a: torch.Tensor, b: torch.Tensor, alpha: float = 0.85) -> torch.Tensor:
    """Per-pixel photometric error pe(A, B) of eq. 1, channel-averaged.

    The formula ``alpha/2 * (1 - SSIM) + (1 - alpha) * |a - b|``, computed as
    ``alpha * clamp((1 - SSIM) / 2, 0, 1) + (1 - alpha) * |a - b|``: the same thing, with the
    SSIM term clamped to [0, 1] as monodepth2 does (round-off can push SSIM slightly past +-1).

    Args:
        a, b: (B, C, H, W) images, intensities in [0, 1].
        alpha: weight of the SSIM term (0.85 in the paper, Sec. III-A).
    Returns:
        (B, 1, H, W) error, each term averaged over channels.
    """
    l1 = (a - b).abs().mean(1, keepdim=True)
    ssim_term = ((1 - ssim(a, b)) / 2).clamp(0, 1).mean(1, keepdim=True)
    return alpha * ssim_term + (1 - alpha) * l1


def min_reprojection(errors: list[torch.Tensor], valid: list[torch.Tensor] | None = None
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-pixel minimum of the errors over the source frames (L_p, eq. 3).

    Args:
        errors: list of (B, 1, H, W), one per source frame (e.g. pe(I_t, I_{t'->t})).
        valid: optional list of (B, 1, H, W) bool / 0-1 masks, one per source; an invalid
            source pixel counts as +inf, i.e. it never wins the minimum.
    Returns:
        error: (B, 1, H, W) the minimum over the valid sources. Where no source is valid it is 0
            (not +inf, so that products with a 0 mask and means stay finite).
        any_valid: (B, 1, H, W) bool, False where no source is valid; all True without masks.
            Multiply it into the loss mask (e.g. with the automask).
    """
    e = torch.stack(errors)                                 # (S, B, 1, H, W)
    if valid is None:
        return e.min(0).values, torch.ones_like(e[0], dtype=torch.bool)
    v = torch.stack([m.bool() for m in valid])
    best = torch.where(v, e, torch.full_like(e, float("inf"))).min(0).values
    any_valid = v.any(0)
    return torch.where(any_valid, best, torch.zeros_like(best)), any_valid


def identity_error(target: torch.Tensor, sources: list[torch.Tensor], alpha: float = 0.85) -> torch.Tensor:
    """(B, 1, H, W) the photometric error of not warping at all, the smaller over the sources:
    what the automask compares against (monodepth2). No gradient flows through it."""
    with torch.no_grad():
        return torch.stack([photometric_error(target, s, alpha) for s in sources]).min(0).values


def automask(reprojection_min: torch.Tensor, identity_min: torch.Tensor) -> torch.Tensor:
    """Auto-mask mu of eq. 4 (monodepth2): 1 where warping beats not warping at all.

    ``mu = [min_t' pe(I_t, I_t'->t) < min_t' pe(I_t, I_t')]``. Pixels that look the same in the
    unwarped source (a static camera, a texture-less region, something moving with the camera)
    are masked out. Ties count as masked out (strict <); monodepth2 breaks them with tiny random
    noise instead, which is not needed here.

    Args:
        reprojection_min, identity_min: (B, 1, H, W), e.g. from min_reprojection.
    Returns:
        (B, 1, H, W) float 0/1, no gradient.
    """
    return (reprojection_min < identity_min).to(reprojection_min.dtype)


def _dx(t: torch.Tensor) -> torch.Tensor:
    """Forward difference along x (columns): (B, C, H, W) -> (B, C, H, W-1)."""
    return t[..., :, 1:] - t[..., :, :-1]


def _dy(t: torch.Tensor) -> torch.Tensor:
    """Forward difference along y (rows): (B, C, H, W) -> (B, C, H-1, W)."""
    return t[..., 1:, :] - t[..., :-1, :]


def smoothness(disp: torch.Tensor, img: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness L_s of eq. 5 on the mean-normalised inverse depth -> scalar.

    ``d* = disp / mean_HW(disp)`` (Wang et al. 2018: without it the loss shrinks by shrinking
    the disparity), then ``mean |dx d*| exp(-mean_c |dx I|) + mean |dy d*| exp(-mean_c |dy I|)``:
    disparity may change where the image has an edge.

    Args:
        disp: (B, 1, H, W) inverse depth, positive.
        img: (B, C, H, W) the target image; gradients averaged over channels.
    Returns:
        scalar.
    """
    # clamp: only guards an all-zero disparity against 0/0; positive inputs keep exact scale
    # invariance (monodepth2 adds 1e-7 instead, which breaks it slightly)
    d = disp / disp.mean(dim=(2, 3), keepdim=True).clamp(min=1e-7)
    wx = torch.exp(-_dx(img).abs().mean(1, keepdim=True))
    wy = torch.exp(-_dy(img).abs().mean(1, keepdim=True))
    return (_dx(d).abs() * wx).mean() + (_dy(d).abs() * wy).mean()


def inverse_depth_loss(pred_disp: torch.Tensor, ref_disp: torch.Tensor,
                       valid: torch.Tensor) -> torch.Tensor:
    """Inverse-depth supervision L_dt of eqs. 7a-7c and 8 (after Alhashim & Wonka 2018) -> scalar.

    ``L_dt = 1/N sum_i 0.1 |d^ - d| + |dx d^ - dx d| + |dy d^ - dy d| + (1 - SSIM(d^, d)) / 2``
    with N the number of valid pixels. Only valid data enter: a gradient term only where both
    pixels of the difference are valid, the SSIM term only where its whole 3x3 window (after
    reflection padding) is valid. So the prediction at invalid pixels has no effect on the loss,
    and the reference there may be anything (inf from 1/0 included).

    SSIM uses the same window and constants as the photometric error; c1, c2 assume values of
    order 1, so the disparity unit matters (e.g. 1/mm vs normalised disparity).

    Args:
        pred_disp, ref_disp: (B, 1, H, W) inverse depth.
        valid: (B, 1, H, W) bool / 0-1, where the reference is defined (depth > 0).
    Returns:
        scalar.
    """
    m = valid.bool()
    zero = torch.zeros_like(pred_disp)
    # replace invalid values by a constant first, so nothing non-finite reaches any term
    p = torch.where(m, pred_disp, zero)
    r = torch.where(m, ref_disp, zero)
    n = m.sum().clamp(min=1)

    l1 = torch.where(m, (p - r).abs(), zero).sum()
    mx = m[..., :, 1:] & m[..., :, :-1]
    my = m[..., 1:, :] & m[..., :-1, :]
    gx = (_dx(p) - _dx(r)).abs()
    gy = (_dy(p) - _dy(r)).abs()
    grad = (torch.where(mx, gx, torch.zeros_like(gx)).sum()
            + torch.where(my, gy, torch.zeros_like(gy)).sum())
    # a pixel's 3x3 window is all valid iff no invalid pixel lies in it
    invalid = F.pad((~m).to(p.dtype), (1, 1, 1, 1), mode="reflect")
    window_ok = F.max_pool2d(invalid, 3, stride=1) == 0
    ssim_term = torch.where(window_ok, (1 - ssim(p, r)) / 2, zero).sum()
    return (0.1 * l1 + grad + ssim_term) / n


def pose_loss(pred_axis_angle: torch.Tensor, pred_translation: torch.Tensor,
              ref_axis_angle: torch.Tensor, ref_translation: torch.Tensor,
              zeta: float = 15.0, theta: float = 160.0) -> torch.Tensor:
    """Direct pose supervision L_pose of eq. 9 for one direction t -> t', batch mean -> scalar.

    ``zeta * ||x^ - x||_2 + theta * ||r^ - r||_2`` with x the translation and r the axis-angle
    rotation vector of T_{t->t'}; zeta = 15, theta = 160 (Sec. III-A). Eq. 10 sums this over
    the source frames: call once per direction and add.

    Args:
        pred_axis_angle, ref_axis_angle: (B, 3) radians.
        pred_translation, ref_translation: (B, 3) in the data's unit: train.data hands out
            translations in units of depth_scale (the training data's median depth, mm), not
            mm, so zeta weighs a translation error of one median depth like 15 / 160 rad.
    Returns:
        scalar, the sum of pose_loss_parts.
    """
    trans, rot = pose_loss_parts(pred_axis_angle, pred_translation, ref_axis_angle,
                                 ref_translation, zeta, theta)
    return trans + rot


def pose_loss_parts(pred_axis_angle: torch.Tensor, pred_translation: torch.Tensor,
                    ref_axis_angle: torch.Tensor, ref_translation: torch.Tensor,
                    zeta: float = 15.0, theta: float = 160.0) -> tuple[torch.Tensor, torch.Tensor]:
    """The two weighted parts of pose_loss, (zeta * mean ||x^ - x||, theta * mean ||r^ - r||),
    scalars; logged apart (pose_trans, pose_rot) so the balance the constants strike is seen."""
    dx = torch.linalg.vector_norm(pred_translation - ref_translation, dim=-1)
    dr = torch.linalg.vector_norm(pred_axis_angle - ref_axis_angle, dim=-1)
    return zeta * dx.mean(), theta * dr.mean()


# --------------------------------------------------------------------------------------------
# The three methods (Sections II-B, II-C, II-D). Sources are t-1 ("prev") and t+1 ("next"); a
# transform T_s_t maps target-frame points into source s (the paper's T_{t -> t'}).

SOURCES = ("prev", "next")


@dataclass(frozen=True)
class LossWeights:
    """The paper's constants (Sec. III-A); all configurable."""
    alpha: float = 0.85          # SSIM vs L1 in pe (eq. 1)
    smoothness: float = 1e-3     # lambda (eq. 6)
    gamma: float = 30.0          # L_dt in L_su (eq. 10)
    psi: float = 15.0            # mu L_p in L_su
    zeta: float = 15.0           # translation in L_pose (eq. 9)
    theta: float = 160.0         # rotation in L_pose


@dataclass(frozen=True)
class PhotometricTerm:
    """A min-reprojection photometric term with its automask: error and mask (B, 1, H, W)."""
    error: torch.Tensor
    mask: torch.Tensor

    def loss(self) -> torch.Tensor:
        """(1/N) sum_i mu^i L^i over all N pixels, as in eqs. 6, 10 and 13."""
        return (self.mask * self.error).mean()

    def masked_mean(self) -> torch.Tensor:
        """Mean over the pixels the mask keeps (what 'near zero at the ground truth' means)."""
        return masked_mean(self.error, self.mask > 0)


def photometric_term(target: torch.Tensor, sources: list[torch.Tensor], depth: torch.Tensor,
                     transforms: list[torch.Tensor], K: torch.Tensor, identity_min: torch.Tensor,
                     alpha: float = 0.85, light: Compensation | None = None,
                     exposure_ratios: list[torch.Tensor] | None = None,
                     image_mask: torch.Tensor | None = None, memo: Memo | None = None) -> PhotometricTerm:
    """min over sources of pe(I_t, I_s->t) warped with `depth` (B,1,H,W) and T_s_t (B,4,4),
    masked by the automask against identity_min and by where some source is valid.

    light: None compares the plain warped source (photometric constancy, the paper). A
    Compensation relights the warped source for the co-located spotlight first
    (train.lighting.compensate: linear light x e_t/e_s x E_t/E_s x per-pair gain, back to the
    camera's values) and drops the pixels its model cannot explain (saturated, grazing, outside
    the beam). exposure_ratios: per source, (B,) e_t / e_s of the frames' exposures (meta.json
    "exposures"), used by the light model only. image_mask: (B, 1, H, W), 1 inside the lens
    mask (meta.json "mask"): a target pixel outside it, or whose warped source sample reads
    any pixel outside the source's mask (a bilinear tap in the black border), is not valid.
    memo: the light model's shared parts are computed once per step (train.memo)."""
    errors, valid = [], []
    for k, (src, T) in enumerate(zip(sources, transforms)):
        if light is None:
            warped, ok = warp(src, depth, T, K)
        else:
            ratio = exposure_ratios[k] if exposure_ratios is not None else None
            warped, ok = compensate(target, src, depth, T, K, light, ratio, memo)
        if image_mask is not None:
            inside, _ = warp(image_mask.to(src.dtype), depth, T, K)
            ok = ok & (inside >= 1 - 1e-4) & (image_mask > 0.5)
        errors.append(photometric_error(target, warped, alpha))
        valid.append(ok)
    error, any_valid = min_reprojection(errors, valid)
    return PhotometricTerm(error, automask(error, identity_min) * any_valid)


@dataclass(frozen=True)
class LossInputs:
    """What a method's loss reads: the batch, the networks' outputs and their depth per scale.

    scaled: (scale, scaled disparity, depth) per scale, every disparity upsampled to the input
    size (multi-scale as monodepth2); identity_min: the photometric error of not warping at
    all, which the automask compares against."""
    target: torch.Tensor
    K: torch.Tensor
    sources: list[torch.Tensor]
    pred_T: list[torch.Tensor]
    ref_T: list[torch.Tensor]
    ref_depth: torch.Tensor
    identity_min: torch.Tensor
    disps: dict[int, torch.Tensor]
    scaled: list[tuple[int, torch.Tensor, torch.Tensor]]
    min_depth: float
    max_depth: float
    alpha: float
    light: Compensation | None
    exposure_ratios: list[torch.Tensor] | None = None   # per source, e_t / e_s (B,)
    image_mask: torch.Tensor | None = None              # (B, 1, H, W) 1 inside the lens mask
    memo: Memo = field(default_factory=Memo)            # what several terms of this step share

    def photometric(self, depth: torch.Tensor, transforms: list[torch.Tensor]) -> torch.Tensor:
        return photometric_term(self.target, self.sources, depth, transforms, self.K, self.identity_min,
                                self.alpha, self.light, self.exposure_ratios, self.image_mask, self.memo).loss()

    def over_scales(self, term) -> torch.Tensor:
        """mean over scales of term(scale, scaled disparity, depth)."""
        total = 0
        for s, scaled_disp, depth in self.scaled:
            total = total + term(s, scaled_disp, depth) / len(self.scaled)
        return total

    def smoothness(self) -> torch.Tensor:
        """L_s of every scale at that scale's image, weighted 1 / 2^s, averaged over scales."""
        def at(s, *_):
            small = F.interpolate(self.target, size=self.disps[s].shape[-2:], mode="area") if s else self.target
            return smoothness(disp_to_depth(self.disps[s], self.min_depth, self.max_depth)[0], small) / 2 ** s
        return self.over_scales(at)


Terms = dict[str, torch.Tensor]


def self_loss(x: LossInputs, w: LossWeights) -> tuple[torch.Tensor, Terms]:
    """L_un = mean(mu L_p) + lambda L_s (eq. 6)."""
    terms = {"photometric": x.over_scales(lambda s, d, depth: x.photometric(depth, x.pred_T)),
             "smoothness": x.smoothness()}
    return terms["photometric"] + w.smoothness * terms["smoothness"], terms


def direct_loss(x: LossInputs, w: LossWeights) -> tuple[torch.Tensor, Terms]:
    """L_su = psi mean(mu L_p) + gamma L_dt + sum_s L_pose^{t->s} (eq. 10); logs L_pose's parts
    too (pose_trans + pose_rot = pose)."""
    valid = x.ref_depth > 0
    ref_disp = torch.where(valid, 1.0 / x.ref_depth.clamp(min=1e-6), torch.zeros_like(x.ref_depth))
    terms = {"photometric": x.over_scales(lambda s, d, depth: x.photometric(depth, x.pred_T)),
             "depth": x.over_scales(lambda s, scaled_disp, d: inverse_depth_loss(scaled_disp, ref_disp, valid))}
    pose, pose_trans, pose_rot = 0, 0, 0
    for pred, ref in zip(x.pred_T, x.ref_T):
        (r_hat, x_hat), (r, t) = mat_to_pose_vec(pred), mat_to_pose_vec(ref)
        trans, rot = pose_loss_parts(r_hat, x_hat, r, t, w.zeta, w.theta)
        pose, pose_trans, pose_rot = pose + (trans + rot), pose_trans + trans, pose_rot + rot
    terms.update(pose=pose, pose_trans=pose_trans, pose_rot=pose_rot)
    return w.psi * terms["photometric"] + w.gamma * terms["depth"] + terms["pose"], terms


def generalized_loss(x: LossInputs, w: LossWeights) -> tuple[torch.Tensor, Terms]:
    """L_gen = mean(mu_dp L_d->p) + mean(mu_rp L_r->p) + L_un (eq. 13). L_d->p warps with the
    predicted depth and the reference pose, so its gradient reaches only the depth network;
    L_r->p warps with the reference depth and the predicted pose, so only the pose network."""
    terms = {"photometric": x.over_scales(lambda s, d, depth: x.photometric(depth, x.pred_T)),
             "smoothness": x.smoothness(),
             "depth_to_photo": x.over_scales(lambda s, d, depth: x.photometric(depth, x.ref_T)),
             "ref_to_photo": x.photometric(x.ref_depth, x.pred_T)}   # no predicted depth: counted once
    total = (terms["depth_to_photo"] + terms["ref_to_photo"] + terms["photometric"]
             + w.smoothness * terms["smoothness"])
    return total, terms


# Method name -> its loss; the names (and what each method needs) are train.methods.METHODS.
LOSSES = {"self": self_loss, "direct": direct_loss, "generalized": generalized_loss}


def method_loss(method: str, batch: dict, disps: dict[int, torch.Tensor],
                poses: dict[str, torch.Tensor], min_depth: float, max_depth: float,
                weights: LossWeights = LossWeights(), light: Compensation | None = None
                ) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss of one method (LOSSES[method]) and its terms (floats, for logging).

    batch: the TripletDataset dict (target, prev, next, K, depth, T_prev_t, T_next_t; with them
        exposure_ratio_prev / _next, used by the light model, and mask, the lens mask that every
        photometric term leaves out).
    disps: {scale: (B, 1, H/2^s, W/2^s) sigmoid disparity} from the depth network.
    poses: {"prev": T_prev_t, "next": T_next_t} (B, 4, 4) predicted by the pose network.

    Multi-scale as monodepth2: every scale's disparity is upsampled to the input size and the
    photometric and depth terms are averaged over scales; the smoothness of scale s uses the
    image at that scale, weighted 1 / 2^s. Terms that do not use the predicted depth (L_r->p,
    L_pose) are counted once. Invalid reference depth (0) and out-of-view pixels never
    contribute.

    light: None (the paper) or a Compensation: every photometric term (L_p, L_d->p, L_r->p)
    then relights its warped sources (photometric_term). The images must be the un-augmented
    frames (TripletDataset's prev/target/next), as the light model needs the camera's values.
    """
    if method not in LOSSES:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got '{method}'")
    target = batch["target"]
    sources = [batch[s] for s in SOURCES]
    H, W = target.shape[-2:]
    identity_min = identity_error(target, sources, weights.alpha)
    scaled = []
    for s in sorted(disps):
        disp = F.interpolate(disps[s], size=(H, W), mode="bilinear", align_corners=False)
        scaled.append((s, *disp_to_depth(disp, min_depth, max_depth)))
    inputs = LossInputs(target, camera_of(batch), sources, [poses[s] for s in SOURCES],
                        [batch[f"T_{s}_t"] for s in SOURCES], batch["depth"], identity_min, disps, scaled,
                        min_depth, max_depth, weights.alpha, light,
                        [batch[f"exposure_ratio_{s}"] for s in SOURCES] if "exposure_ratio_prev" in batch else None,
                        batch.get("mask"))
    total, terms = LOSSES[method](inputs, weights)
    logged = {k: float(v.detach()) for k, v in terms.items()}
    logged["total"] = float(total.detach())
    return total, logged
