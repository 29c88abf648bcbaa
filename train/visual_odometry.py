"""A classical monocular visual-odometry baseline (OpenCV), the extra row of Table II.

Frame to frame: Shi-Tomasi corners tracked with pyramidal Lucas-Kanade (kept only when the
backward track returns within 1 px), the essential matrix by RANSAC (Nister's five-point solver,
cv2.findEssentialMat), and the relative pose from it by the cheirality test (cv2.recoverPose).
recoverPose returns T_{i+1}_i = [R | t] (points of camera i into camera i+1) with |t| = 1; the
step length comes from scale propagation: points triangulated from this pair and from the
previous one are both expressed in camera i, and the median ratio of their depths carries the
previous step's scale over (the textbook monocular VO of Scaramuzza & Fraundorfer, "Visual
Odometry Part I", IEEE RAM 2011, Sec. "2D-to-2D"). The overall scale is left to the Umeyama
Sim(3) alignment of pose_ape, as for the networks.

A step is *lost* when too few tracks survive, RANSAC finds no unique essential matrix or too few
inliers pass the cheirality test; a lost step keeps the camera where it was (identity motion),
and the corners are detected afresh. `tracked` is the fraction of steps that were not lost, the
counterpart of the paper's "ORB-SLAM tracked 16 of 150 frames".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["VOResult", "run_vo"]

MIN_TRACKS = 30          # fewer surviving tracks than this: the step is lost
MIN_INLIERS = 20         # fewer cheirality inliers than this: the step is lost
MIN_COMMON = 8           # fewer points seen by both pairs: keep the previous step length
MAX_CORNERS = 800
RANSAC_PX = 0.25         # epipolar inlier threshold


@dataclass
class VOResult:
    poses: np.ndarray        # (N, 4, 4) camera-to-world, frame 0 at the identity, arbitrary scale
    lost: np.ndarray         # (N - 1,) bool: step i -> i + 1 was lost

    @property
    def tracked(self) -> float:
        return float(1.0 - self.lost.mean()) if len(self.lost) else 1.0


def _gray(rgb: np.ndarray) -> np.ndarray:
    import cv2
    return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)


def _detect(gray: np.ndarray) -> np.ndarray:
    import cv2
    pts = cv2.goodFeaturesToTrack(gray, MAX_CORNERS, qualityLevel=0.005, minDistance=5, blockSize=7)
    return np.zeros((0, 2), np.float32) if pts is None else pts.reshape(-1, 2)


def _track(a: np.ndarray, b: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tracks of pts from image a into image b: (positions in b (M, 2), keep mask (len(pts),))."""
    import cv2
    if len(pts) == 0:
        return np.zeros((0, 2), np.float32), np.zeros(0, bool)
    lk = dict(winSize=(21, 21), maxLevel=3,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    fwd, ok1, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, None, **lk)
    back, ok2, _ = cv2.calcOpticalFlowPyrLK(b, a, fwd, None, **lk)
    h, w = a.shape
    inside = (fwd[:, 0] >= 0) & (fwd[:, 0] <= w - 1) & (fwd[:, 1] >= 0) & (fwd[:, 1] <= h - 1)
    keep = ok1[:, 0].astype(bool) & ok2[:, 0].astype(bool) & inside \
        & (np.linalg.norm(back - pts, axis=1) < 1.0)
    return fwd[keep], keep


def _triangulate_depths(K, R, t, p0, p1) -> np.ndarray:
    """z in camera 0 of the points seen at p0 (camera 0 = [I|0]) and p1 (camera 1 = [R|t])."""
    import cv2
    X = cv2.triangulatePoints(K @ np.eye(3, 4), K @ np.hstack([R, t.reshape(3, 1)]),
                              p0.T.astype(np.float64), p1.T.astype(np.float64))
    return X[2] / np.where(np.abs(X[3]) < 1e-12, 1e-12, X[3])


def _relative_pose(p0, p1, K):
    """(R, t, inlier mask) of T_1_0 from matched pixels, or None. findEssentialMat may return
    up to 10 stacked candidates (near-degenerate motion): the one with most cheirality inliers wins."""
    import cv2
    # Tracks are sub-pixel and steps small: a 0.25 px epipolar threshold halved the rotation
    # error per step against 1 px on rendered sequences (0.11 vs 0.29 degrees).
    E, inl = cv2.findEssentialMat(p0, p1, K, method=cv2.RANSAC, prob=0.999, threshold=RANSAC_PX)
    if E is None or inl is None:
        return None
    best = None
    for k in range(0, E.shape[0] - 2, 3):
        # distanceThresh: points farther than this many baselines count as at infinity and fail
        # the cheirality test. OpenCV's default of 50 rejects everything here (0.3 mm steps at
        # 30 mm depth are 100 baselines), so allow far points.
        n, R, t, mask, _ = cv2.recoverPose(E[k:k + 3], p0, p1, K, distanceThresh=1e4, mask=inl.copy())
        if n >= MIN_INLIERS and (best is None or n > best[0]):
            best = (n, R, t, mask)
    return None if best is None else best[1:]


def _step(p0, p1, ids, K, depth_prev: dict, last_length: float):
    """One frame-to-frame step from tracks p0 -> p1 (point ids `ids`), or None when lost.

    Returns (T_1_0 (4, 4) with its translation at the propagated scale, step length, depths of
    the inlier points in camera 1 at that scale keyed by id, for the next step)."""
    if len(p1) < MIN_TRACKS:
        return None
    pose = _relative_pose(p0, p1, K)
    if pose is None:
        return None
    R, t, inliers = pose
    good = inliers.ravel() > 0
    z0 = _triangulate_depths(K, R, t, p0[good], p1[good])        # depths in camera 0, |t| = 1
    pairs = [(depth_prev[i], z) for i, z in zip(ids[good], z0) if i in depth_prev and z > 0]
    # the previous pair saw these points at depth_prev (camera 0, world scale): their ratio
    # carries the scale over; with no overlap, assume the last step's length
    length = float(np.median([a / b for a, b in pairs])) if len(pairs) >= MIN_COMMON else last_length
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t.ravel() * length
    X0 = np.linalg.inv(K) @ np.vstack([p0[good].T, np.ones(good.sum())]) * (z0 * length)
    z1 = (R @ X0)[2] + T[2, 3]
    return T, length, {int(i): float(z) for i, z in zip(ids[good], z1) if z > 0}


def run_vo(frames, K: np.ndarray) -> VOResult:
    """Monocular VO over an iterable of (H, W, 3) uint8 RGB frames with pinhole K (3, 3)."""
    K = np.asarray(K, np.float64)
    poses, lost = [np.eye(4)], []
    prev = pts = ids = None
    next_id, length, depth_prev = 0, 1.0, {}
    for rgb in frames:
        gray = _gray(rgb)
        if prev is not None:
            p1, keep = _track(prev, gray, pts)
            step = _step(pts[keep], p1, ids[keep], K, depth_prev, length)
            lost.append(step is None)
            if step is None:                      # stay put, start again from fresh corners
                poses.append(poses[-1].copy())
                pts, ids, depth_prev = np.zeros((0, 2), np.float32), np.zeros(0, int), {}
            else:
                T_1_0, length, depth_prev = step
                poses.append(poses[-1] @ np.linalg.inv(T_1_0))   # P_1 = P_0 @ T_0_1
                pts, ids = p1, ids[keep]
        if pts is None or len(pts) < MAX_CORNERS // 2:             # top up with fresh corners
            fresh = _detect(gray)
            if pts is not None and len(pts):
                fresh = fresh[np.min(np.linalg.norm(fresh[:, None] - pts[None], axis=2), axis=1) > 5]
                pts = np.vstack([pts, fresh]).astype(np.float32)
            else:
                pts = fresh
            ids = np.concatenate([ids if ids is not None else np.zeros(0, int),
                                  np.arange(next_id, next_id + len(fresh))])
            next_id += len(fresh)
        prev = gray
    return VOResult(np.stack(poses), np.array(lost, bool))
