"""Camera geometry in torch: back-projection, projection, image warping, pose vectors.

Conventions (docs/design.md, "Conventions"): OpenCV camera axes (x right, y down, z forward); the centre of pixel
(u, v) has coordinates (u, v), so a centred camera has cx = (W - 1) / 2; depth is z-depth for
a pinhole ``K``, and range along the pixel's ray for a :class:`LensCamera` (a wide-angle lens,
docs/optics.md), which every function here takes in place of ``K``;
``T_s_t`` maps target-frame points to the source frame, ``T_s_t = inv(P_s) @ P_t`` for
camera-to-world poses. Rotation vectors are axis-angle in radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

__all__ = [
    "LensCamera", "camera_of", "pixel_grid", "backproject", "transform_points", "project", "warp",
    "axis_angle_to_matrix", "matrix_to_axis_angle", "pose_vec_to_mat", "mat_to_pose_vec",
]

# Below this squared angle the Rodrigues coefficients use their Taylor series: the closed forms
# divide by theta, and sqrt has an infinite derivative at 0. The first dropped Taylor term is
# below theta^6 / 5040 ~ 2e-22 here, far under float64 resolution relative to 1.
_SMALL_ANGLE_SQ = 1e-6

# Slack (pixels) of the inside-the-image test, so that round-off (u = -1e-16 for a pixel that
# maps onto column 0) does not drop the border pixels; sampling that far outside mixes in at
# most 0.1 % of the zero padding.
_BORDER_TOL = 1e-3


@dataclass
class LensCamera:
    """A radially symmetric wide-angle lens (OPENCV_FISHEYE, OMNIDIRECTIONAL) in torch, batched,
    made from endosim.lens.radial_camera's tables (train.data puts them in each item):

    rays (B, 3, H, W) unit rays of the pixel centres (exact back-projection: depth is range);
    radial (B, N) the lens radius R(theta) at N angles evenly from 0 to theta_max (B,);
    affine (B, 2, 3) pixel = affine @ (R(theta) (cos phi, sin phi), 1).
    Projection interpolates R linearly (N = 2048 samples: ~1e-5 px) and is differentiable.
    """
    rays: torch.Tensor
    radial: torch.Tensor
    theta_max: torch.Tensor
    affine: torch.Tensor

    def project(self, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 3, H, W) points -> (uv (B, 2, H, W), signed range (B, 1, H, W): negative where
        the lens has no pixel for the point, beyond theta_max)."""
        B, _, H, W = X.shape
        x, y, z = X[:, 0], X[:, 1], X[:, 2]
        r_xy = torch.sqrt((x * x + y * y).clamp(min=1e-20))
        theta = torch.atan2(r_xy, z)                                   # (B, H, W)
        n = self.radial.shape[-1]
        pos = (theta / self.theta_max.reshape(B, 1, 1) * (n - 1)).clamp(0, n - 1)
        # the last interval takes theta_max itself (in float32, n - 1 - 1e-6 rounds to n - 1,
        # and a floor there indexed past the table: a fisheye run crashed on such a point)
        i0 = pos.floor().long().clamp(max=n - 2)
        frac = pos - i0
        table = self.radial.reshape(B, n)
        r0 = torch.gather(table, 1, i0.reshape(B, -1)).reshape(B, H, W)
        r1 = torch.gather(table, 1, (i0 + 1).reshape(B, -1)).reshape(B, H, W)
        radius = r0 + (r1 - r0) * frac
        p = torch.stack([radius * x / r_xy, radius * y / r_xy, torch.ones_like(radius)], 1)   # (B, 3, H, W)
        uv = (self.affine @ p.reshape(B, 3, H * W)).reshape(B, 2, H, W)
        dist = X.norm(dim=1, keepdim=True)
        seen = (theta < self.theta_max.reshape(B, 1, 1))[:, None]
        return uv, torch.where(seen, dist, -dist)

    def to(self, device) -> "LensCamera":
        return LensCamera(*(t.to(device) for t in (self.rays, self.radial, self.theta_max, self.affine)))


LENS_KEYS = ("lens_rays", "lens_radial", "lens_theta_max", "lens_affine")


def camera_of(batch: dict):
    """The camera of a TripletDataset batch: its K (B, 3, 3), or a LensCamera when the batch
    carries a wide-angle lens (keys lens_rays, lens_radial, lens_theta_max, lens_affine)."""
    if "lens_rays" in batch:
        return LensCamera(*(batch[k] for k in LENS_KEYS))
    return batch["K"]


def pixel_grid(H: int, W: int, dtype: torch.dtype = torch.float32,
               device: torch.device | str | None = None) -> torch.Tensor:
    """Homogeneous pixel coordinates (u, v, 1) of every pixel centre -> (1, 3, H, W).

    ``u`` is the column index and ``v`` the row index (pixel centres at integer coordinates).
    """
    v, u = torch.meshgrid(torch.arange(H, dtype=dtype, device=device),
                          torch.arange(W, dtype=dtype, device=device), indexing="ij")
    return torch.stack([u, v, torch.ones_like(u)]).unsqueeze(0)


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Camera-frame 3D points of every pixel: ``X = depth * K^-1 (u, v, 1)``.

    Args:
        depth: (B, 1, H, W) z-depth.
        K: (B, 3, 3) intrinsics (a leading 1 broadcasts over the batch).
    Returns:
        (B, 3, H, W) points in the camera frame.
    """
    if isinstance(K, LensCamera):
        return K.rays * depth                           # range along each unit ray
    B, _, H, W = depth.shape
    pix = pixel_grid(H, W, depth.dtype, depth.device).reshape(1, 3, H * W)
    rays = torch.linalg.inv(K) @ pix                       # (B, 3, HW), z component 1
    return (rays * depth.reshape(B, 1, H * W)).reshape(B, 3, H, W)


def transform_points(T: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
    """Apply a rigid transform: ``R X + t``.

    Args:
        T: (B, 4, 4) transform (a leading 1 broadcasts over the batch).
        X: (B, 3, H, W) points.
    Returns:
        (B, 3, H, W) transformed points.
    """
    B, _, H, W = X.shape
    Y = T[:, :3, :3] @ X.reshape(B, 3, H * W) + T[:, :3, 3:]
    return Y.reshape(B, 3, H, W)


def project(X: torch.Tensor, K: torch.Tensor, eps: float = 1e-6
            ) -> tuple[torch.Tensor, torch.Tensor]:
    """Pinhole projection of camera-frame points.

    Args:
        X: (B, 3, H, W) points in the camera frame.
        K: (B, 3, 3) intrinsics (a leading 1 broadcasts over the batch).
        eps: z is clamped to at least eps before dividing, so points at or behind the camera
            give finite (meaningless) pixel coordinates; callers mask them with ``z > eps``.
    Returns:
        uv: (B, 2, H, W) pixel coordinates (u column, v row).
        z: (B, 1, H, W) depth of each point along the optical axis (unclamped). For a
            LensCamera: the point's range, negative where the lens has no pixel for it.
    """
    if isinstance(K, LensCamera):
        return K.project(X)
    B, _, H, W = X.shape
    p = (K @ X.reshape(B, 3, H * W)).reshape(B, 3, H, W)
    z = X[:, 2:3]
    uv = p[:, :2] / p[:, 2:3].clamp(min=eps)
    return uv, z


def warp(src: torch.Tensor, depth_tgt: torch.Tensor, T_s_t: torch.Tensor, K: torch.Tensor,
         eps: float = 1e-6) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample the source image at the projection of every target pixel (inverse warping).

    Args:
        src: (B, C, H, W) source image.
        depth_tgt: (B, 1, H, W) z-depth of the target frame, 0 where there is no surface.
        T_s_t: (B, 4, 4) maps target-frame points to the source frame.
        K: (B, 3, 3) intrinsics shared by both frames.
        eps: smallest source-frame z counted as in front of the camera.
    Returns:
        warped: (B, C, H, W) the source resampled into the target view (bilinear, zeros outside).
        valid: (B, 1, H, W) bool: target depth > 0, the point lies in front of the source camera
            (z > eps) and projects inside the source image (0 <= u <= W-1, 0 <= v <= H-1, up
            to 1e-3 pixel of round-off slack).
    """
    B, _, H, W = src.shape
    X_s = transform_points(T_s_t, backproject(depth_tgt, K))
    uv, z = project(X_s, K, eps)
    u, v = uv[:, 0], uv[:, 1]                              # (B, H, W) each
    tol = _BORDER_TOL
    inside = (u >= -tol) & (u <= W - 1 + tol) & (v >= -tol) & (v <= H - 1 + tol)
    valid = (depth_tgt > 0) & (z > eps) & inside[:, None]
    # Beyond one pixel outside the image bilinear sampling with zero padding returns exactly 0
    # with zero gradient, so this clamp changes nothing except keeping huge coordinates (points
    # near z = 0) from overflowing grid_sample's integer index arithmetic.
    u = u.clamp(-2.0, W + 1.0)
    v = v.clamp(-2.0, H + 1.0)
    # align_corners=True puts normalised -1 and +1 at the *centres* of the first and last pixels,
    # i.e. at u = 0 and u = W - 1, which is our "centre of pixel u has coordinate u".
    # (align_corners=False would put -1 at the left edge u = -0.5: a half-pixel shift.)
    # max(W - 1, 1) keeps a one-pixel-wide image finite (its only centre maps to -1).
    x_n = 2.0 * u / max(W - 1, 1) - 1.0
    y_n = 2.0 * v / max(H - 1, 1) - 1.0
    grid = torch.stack([x_n, y_n], dim=-1)                 # (B, H, W, 2), x first
    warped = F.grid_sample(src, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    return warped, valid


def _hat(r: torch.Tensor) -> torch.Tensor:
    """(B, 3) -> (B, 3, 3) skew-symmetric matrix with hat(r) @ x = r x x."""
    x, y, z = r.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*r.shape[:-1], 3, 3)


def axis_angle_to_matrix(r: torch.Tensor) -> torch.Tensor:
    """Rotation vector (axis * angle, radians) -> rotation matrix (Rodrigues' formula).

    ``R = I + a hat(r) + b hat(r)^2`` with ``a = sin(t)/t``, ``b = (1 - cos t)/t^2``, t = |r|.
    Near t = 0 the coefficients come from their Taylor series in t^2, so the value and the
    gradient are exact at and around the identity.

    Args:
        r: (B, 3) rotation vectors.
    Returns:
        (B, 3, 3) rotation matrices.
    """
    t2 = (r * r).sum(-1)
    small = t2 < _SMALL_ANGLE_SQ
    # The double where: the closed form is evaluated on a safe angle where it is not used,
    # otherwise its NaN gradient would leak through torch.where.
    t2_safe = torch.where(small, torch.ones_like(t2), t2)
    t = torch.sqrt(t2_safe)
    a = torch.where(small, 1 - t2 / 6 + t2 * t2 / 120, torch.sin(t) / t)
    # 2 sin^2(t/2) rather than 1 - cos(t): no cancellation for small angles in float32
    b = torch.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, 2 * torch.sin(t / 2) ** 2 / t2_safe)
    k = _hat(r)
    eye = torch.eye(3, dtype=r.dtype, device=r.device).expand_as(k)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrix -> rotation vector (axis * angle, angle in [0, pi]).

    Two formulas, each where it is well conditioned:
    - angle below pi/2: the antisymmetric part gives ``w = sin(t) * axis``, and
      ``r = t / sin(t) * w`` (Taylor series of asin(s)/s near the identity);
    - angle from pi/2 to pi: sin(t) -> 0 makes w useless for the axis, so the axis comes from the
      symmetric part ``(R + R^T)/2 - cos(t) I = (1 - cos t) axis axis^T``, and its sign from w.
    At exactly pi both r and -r are correct; which one is returned is unspecified.

    Args:
        R: (B, 3, 3) rotation matrices.
    Returns:
        (B, 3) rotation vectors.
    """
    c = ((R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1.0, 1.0)
    w = torch.stack([R[..., 2, 1] - R[..., 1, 2],
                     R[..., 0, 2] - R[..., 2, 0],
                     R[..., 1, 0] - R[..., 0, 1]], dim=-1) / 2
    s2 = (w * w).sum(-1)
    one = torch.ones_like(c)

    # angle < pi/2 (c >= 0): s = sin(t)
    near_pi = c < 0
    tiny = s2 < _SMALL_ANGLE_SQ
    s = torch.sqrt(torch.where(tiny | near_pi, one, s2))
    factor = torch.where(tiny, 1 + s2 / 6 + 3 * s2 * s2 / 40,      # asin(s)/s series
                         torch.atan2(s, c) / s)
    r_small = factor[..., None] * w

    # angle >= pi/2 (c < 0): axis from the largest-diagonal column of the symmetric part
    one_minus_c = torch.where(near_pi, 1 - c, one)
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    S = (R + R.transpose(-1, -2)) / 2 - c[..., None, None] * eye
    i = S.diagonal(dim1=-2, dim2=-1).argmax(-1)
    col = torch.gather(S, -1, i[..., None, None].expand(*S.shape[:-1], 1))[..., 0]
    s_ii = torch.gather(S.diagonal(dim1=-2, dim2=-1), -1, i[..., None])[..., 0]
    # s_ii >= (1 - c)/3 when c < 0; elsewhere use 1 so the unused branch stays finite
    axis = col / torch.sqrt(torch.where(near_pi, s_ii * one_minus_c, one))[..., None]
    sign = torch.where((axis * w).sum(-1) < 0, -one, one)
    # clamp: sqrt has an infinite slope at 0 (angle exactly pi, or the unused branch at identity)
    t = torch.atan2(torch.sqrt(torch.where(near_pi, s2, one).clamp(min=1e-30)), c)
    r_large = (sign * t)[..., None] * axis

    return torch.where(near_pi[..., None], r_large, r_small)


def pose_vec_to_mat(axis_angle: torch.Tensor, translation: torch.Tensor,
                    invert: bool = False) -> torch.Tensor:
    """Pose vector -> 4x4 rigid transform ``[R(axis_angle) | translation]``.

    Args:
        axis_angle: (B, 3) rotation vector, radians.
        translation: (B, 3) translation.
        invert: return the inverse transform ``[R^T | -R^T t]`` instead. A pose network that
            always sees (earlier, later) frames predicts one direction; the other direction
            is its inverse.
    Returns:
        (B, 4, 4) transforms.
    """
    R = axis_angle_to_matrix(axis_angle)
    t = translation[..., None]
    if invert:
        R = R.transpose(-1, -2)
        t = -R @ t
    T = torch.cat([R, t], dim=-1)
    bottom = torch.zeros_like(T[..., :1, :])
    bottom[..., 0, 3] = 1
    return torch.cat([T, bottom], dim=-2)


def mat_to_pose_vec(T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, 4, 4) rigid transform -> (axis_angle (B, 3), translation (B, 3)).

    The inverse of pose_vec_to_mat (rotation angles in [0, pi]).
    """
    return matrix_to_axis_angle(T[..., :3, :3]), T[..., :3, 3]
