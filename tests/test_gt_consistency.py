"""The rendered ground truth agrees with itself: with flat (viewpoint-independent) lighting,
warping frame t+1 into frame t with the stored depth of t and the stored poses reproduces
frame t, and a 1 mm or 1 degree pose error makes it clearly worse. For every anatomy kind:
the stomach (stomach_flat) and the colon (colon_flat, tiny)."""

from __future__ import annotations

import numpy as np
import pytest

from endosim import format as fmt
from warp_numpy import rotation, translation, warp


@pytest.fixture(params=["flat_sequence", "colon_flat_sequence"])
def flat_seq(request):
    """Each kind's flat-lit sequence (conftest's session fixtures, rendered once)."""
    return request.getfixturevalue(request.param)


def warp_error(seq, t: int, s: int, perturb: np.ndarray | None = None) -> tuple[float, int]:
    """Mean absolute error (intensities in [0, 1]) over valid, unoccluded pixels."""
    T_s_t = np.linalg.inv(seq.poses[s]) @ seq.poses[t]
    if perturb is not None:
        T_s_t = perturb @ T_s_t
    target = seq.rgb(t) / 255.0
    warped, valid = warp(seq.rgb(s) / 255.0, seq.depth(t), T_s_t, seq.K, depth_s=seq.depth(s))
    return float(np.abs(warped - target)[valid].mean()), int(valid.sum())


PERTURBATIONS = {
    "+1mm x": translation([1, 0, 0]), "-1mm x": translation([-1, 0, 0]),
    "+1mm z": translation([0, 0, 1]), "-1mm y": translation([0, -1, 0]),
    "+1deg y": rotation([0, 1, 0], 1.0), "-1deg y": rotation([0, 1, 0], -1.0),
    "+1deg x": rotation([1, 0, 0], 1.0), "-1deg z": rotation([0, 0, 1], -1.0),
}


def test_flat_warp_reproduces_the_next_frame(flat_seq):
    seq = fmt.read_sequence(flat_seq)
    h, w = seq.height, seq.width
    for t in range(len(seq) - 1):
        err, n = warp_error(seq, t, t + 1)
        assert n > 0.5 * h * w, f"frame {t}: only {n} valid pixels"
        assert err < 0.02, f"frame {t} <- {t + 1}: mean abs error {err:.4f}"


@pytest.mark.parametrize("name", sorted(PERTURBATIONS))
def test_pose_error_makes_the_warp_worse(flat_seq, name):
    seq = fmt.read_sequence(flat_seq)
    exact, _ = warp_error(seq, 2, 3)
    wrong, _ = warp_error(seq, 2, 3, PERTURBATIONS[name])
    assert wrong > 1.5 * exact, f"{name}: {wrong:.4f} vs exact {exact:.4f}"


def test_scaled_depth_makes_the_warp_worse(flat_seq):
    """Over the pairs 6 frames apart, the stored depth scaled by 0.9 or 1.1 (or more) warps
    worse, by at least 1 %. Measured mean error / mean error at the stored depth (after the
    colon's centreline fix, 214277d): stomach 2.49 (0.9) and 2.17 (1.1), colon 1.088 and 1.056
    (its worst single pair 1.047); the AVX2 stack moves them by < 1e-5. The colon moves only
    0.18 mm a frame at ~29 mm: 3 frames apart its 1.1 ratio was 1.012 and one pair was below 1."""
    seq = fmt.read_sequence(flat_seq)
    gap = 6
    errors = {scale: [] for scale in (0.8, 0.9, 1.0, 1.1, 1.25)}
    for t in range(len(seq) - gap):
        T_s_t = np.linalg.inv(seq.poses[t + gap]) @ seq.poses[t]
        target, src = seq.rgb(t) / 255.0, seq.rgb(t + gap) / 255.0
        for scale in errors:
            warped, valid = warp(src, seq.depth(t) * scale, T_s_t, seq.K)
            errors[scale].append(np.abs(warped - target)[valid].mean())
    ratio = {scale: np.mean(e) / np.mean(errors[1.0]) for scale, e in errors.items()}
    assert all(r > 1.01 for scale, r in ratio.items() if scale != 1.0), ratio


def test_transposed_pose_convention_is_wrong(flat_seq):
    """Using inv(P_t) @ P_s (the other direction) instead of inv(P_s) @ P_t must fail."""
    seq = fmt.read_sequence(flat_seq)
    right, _ = warp_error(seq, 2, 3)
    T_wrong = np.linalg.inv(seq.poses[2]) @ seq.poses[3]
    target = seq.rgb(2) / 255.0
    warped, valid = warp(seq.rgb(3) / 255.0, seq.depth(2), T_wrong, seq.K)
    assert np.abs(warped - target)[valid].mean() > 1.5 * right
