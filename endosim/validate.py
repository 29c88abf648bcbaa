"""Validation of sequence folders against the format (docs/design.md, "Reading and checking").

:func:`validate` (``endosim info``) checks a sequence, or a dataset folder of sequences, beyond
what ``endosim.format.read_sequence`` checks on opening one (meta.json and poses.txt): the
poses' order and rotations, the names in every frame folder and, deep, every frame, channel
file and the mesh. Only numpy and the standard library at import, as endosim.format.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from endosim import format as fmt
from endosim.format import FormatError, Sequence

__all__ = ["validate"]


def validate(path: str | os.PathLike, deep: bool = True) -> dict:
    """Check a sequence folder, or a dataset folder of sequences; raise FormatError at the first problem.

    Always checked: meta.json, poses.txt (one unit-quaternion line per frame, increasing
    timestamps) and that rgb/ and depth/ hold exactly the expected file names. ``deep`` also
    opens every frame and checks its shape, dtype and depth values (finite, >= 0).

    Returns a summary: for a sequence ``frames width height K fps duration_s (frames / fps)
    path_length_mm (sum of camera-centre displacements; None without poses) depth_min_mm
    depth_max_mm depth_median_mm (valid pixels of up to 5 sampled frames; None unless deep, or
    without depth) has_depth has_poses has_mesh``;
    for a dataset ``count frames (total) sequences`` (name -> sequence summary).
    """
    path = Path(path)
    fmt.require_folder(path)
    if fmt.is_sequence(path) or fmt.is_incomplete(path):
        return _validate_sequence(path, deep)
    children = sorted(p for p in path.iterdir() if p.is_dir() and (fmt.is_sequence(p) or fmt.is_incomplete(p)))
    if not children:
        what = "empty folder" if not any(path.iterdir()) else "no meta.json here or in any subfolder"
        raise FormatError(f"{path}: not a sequence or dataset ({what})")
    sequences = {p.name: _validate_sequence(p, deep) for p in children}
    return {
        "kind": "dataset",
        "path": str(path),
        "count": len(sequences),
        "frames": sum(s["frames"] for s in sequences.values()),
        "sequences": sequences,
    }


def _validate_sequence(seq: Path, deep: bool) -> dict:
    """One sequence folder (a folder already): the checks in order, then its summary."""
    s = fmt.read_sequence(seq)
    _check_poses(s)
    _check_folders(s)
    depth_stats: dict[str, Any] = {"depth_min_mm": None, "depth_max_mm": None, "depth_median_mm": None}
    if deep:
        _check_mesh(s)
        _check_frames(s)
        if s.has_depth:
            depth_stats = _depth_stats(s)
    return _summary(s, depth_stats, deep)


def _check_poses(s: Sequence) -> None:
    """Timestamps strictly increasing, every rotation orthonormal with det +1."""
    dt = np.diff(s.timestamps)
    if (dt <= 0).any():
        k = int(np.flatnonzero(dt <= 0)[0])
        raise FormatError(f"{s.path / fmt.POSES_FILE}: timestamps not strictly increasing at frame {k + 1}")
    R = s.poses[:, :3, :3]
    if np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max() > 1e-9 or (np.linalg.det(R) <= 0).any():
        raise FormatError(f"{s.path / fmt.POSES_FILE}: a rotation is not orthonormal with det +1")


def _check_folders(s: Sequence) -> None:
    """rgb/, depth/ (unless declared none) and each listed channel's folder hold exactly the
    expected names; a depth or channel folder meta.json does not declare is refused."""
    seq, n = s.path, len(s)
    _check_frame_files(seq, fmt.RGB_DIR, ".png", n)
    if s.has_depth:
        _check_frame_files(seq, fmt.DEPTH_DIR, ".npy", n)
    elif (seq / fmt.DEPTH_DIR).exists():
        raise FormatError(f"{seq / fmt.DEPTH_DIR}: present, but meta.json declares \"depth\": \"none\"")
    for name in fmt.CHANNELS:
        count = fmt.channel_frames(name, n)
        if s.has_channel(name) and (count or (seq / name).exists()):
            _check_frame_files(seq, name, fmt.CHANNEL_SUFFIX[name], count)
        elif not s.has_channel(name) and (seq / name).exists():
            raise FormatError(f"{seq / name}: present, but meta.json's {fmt.CHANNELS_KEY} does not list "
                              f"{name!r} (left by another render?)")


def _check_frame_files(seq: Path, folder: str, suffix: str, n: int) -> None:
    """``<seq>/<folder>`` holds exactly NNNNNN<suffix> for 0 <= i < n."""
    d = seq / folder
    if not d.is_dir():
        raise FormatError(f"{d}: missing folder")
    expected = {f"{fmt.frame_name(i)}{suffix}" for i in range(n)}
    # Hidden names are skipped: a killed writer can leave its ".<name>.tmp-<pid>" file behind,
    # and that is litter, not an extra frame.
    present = {p.name for p in d.iterdir() if not p.name.startswith(".")}
    missing = sorted(expected - present)
    if missing:
        raise FormatError(f"{d / missing[0]}: missing frame file ({len(missing)} missing in {d})")
    extra = sorted(present - expected)
    if extra:
        raise FormatError(f"{d / extra[0]}: unexpected file (meta.json says frames = {n})")


def _check_mesh(s: Sequence) -> None:
    """mesh.ply, when there is one, reads, and has the faces meta.json's "surfaces" covers."""
    if not s.has_mesh:
        return
    from endosim.ply import PlyError, read_ply
    try:
        _, mesh_faces = read_ply(s.mesh_path)
    except (PlyError, OSError) as e:
        raise FormatError(f"{s.mesh_path}: not a readable mesh ({e})") from None
    ranges = fmt.surface_ranges(s.meta)
    if ranges and max(b for _, b in ranges.values()) != len(mesh_faces):
        raise FormatError(f"{s.mesh_path}: has {len(mesh_faces)} faces, but meta.json's {fmt.SURFACES_KEY} "
                          f"covers {max(b for _, b in ranges.values())}")


def _check_frames(s: Sequence) -> None:
    """Every frame opens and is right (image, depth and its range, channels, lens mask); some
    frame is lit, and some depth map has a surface."""
    seq = s.path
    lit = seen = False
    depth_range = fmt.plausible_depth_range(s.meta)
    for i in range(len(s)):
        # every frame is opened (decodes, its size and mode), not only until one is lit
        lit = bool(s.rgb(i).any()) or lit
        if s.has_depth:
            depth = s.depth(i)
            seen = seen or bool((depth > 0).any())
            if depth_range is not None:
                _check_depth_range(fmt.depth_path(seq, i), depth, depth_range, s.meta)
        _check_channels(s, i)
        _check_masked(s, i)
    if not lit:
        raise FormatError(f"{seq / fmt.RGB_DIR}: every frame is black (all pixels 0): nothing was lit "
                          "or exposed; such a sequence is no data")
    if s.has_depth and not seen:
        raise FormatError(f"{seq / fmt.DEPTH_DIR}: every depth map is 0 (no valid pixel in any frame); "
                          "such depth is no data: write meta.json \"depth\": \"none\" if there is none")


def _check_depth_range(path: Path, depth: np.ndarray, depth_range: tuple[float, float], meta: dict) -> None:
    valid = depth[depth > 0]
    lo, hi = depth_range
    if valid.size and (valid.min() < lo or valid.max() > hi):
        where = (f"meta.json {fmt.DEPTH_RANGE_KEY} [{lo:g}, {hi:g}]" if fmt.DEPTH_RANGE_KEY in meta
                 else f"the plausible range for mm without {fmt.DEPTH_RANGE_KEY}, up to {hi:g}")
        raise FormatError(f"{path}: depth {float(valid.min()):g} to {float(valid.max()):g} mm is outside {where}")


def _check_channels(s: Sequence, i: int) -> None:
    """Frame i's channel files open, and agree with its depth on where there is a surface."""
    surface = s.depth(i) > 0 if s.has_depth else None
    for name in s.channels:
        if i >= fmt.channel_frames(name, len(s)):
            continue
        a = s.channel(name, i)
        if surface is None:
            continue
        hit = (np.any(a != 0, axis=-1) if name == fmt.NORMALS
               else (a != fmt.OCC_NO_SURFACE if name == fmt.OCCLUSION else None))
        if hit is not None and (hit != surface).any():
            what = "normals are 0" if name == fmt.NORMALS else f"code {fmt.OCC_NO_SURFACE} (no surface) is"
            raise FormatError(f"{fmt.channel_path(s.path, name, i)}: {what} at {int((hit != surface).sum())} "
                              "pixels other than where depth is 0")


def _check_masked(s: Sequence, i: int) -> None:
    """Frame i is black, and its depth 0, outside the lens mask (when there is one)."""
    if s.image_mask is None:
        return
    outside = ~s.image_mask
    if s.rgb(i)[outside].any():
        raise FormatError(f"{fmt.rgb_path(s.path, i)}: pixels outside the lens mask (meta.json {fmt.MASK_KEY}) "
                          "are not black")
    if s.has_depth and s.depth(i)[outside].any():
        raise FormatError(f"{fmt.depth_path(s.path, i)}: depth outside the lens mask (meta.json {fmt.MASK_KEY}) "
                          "is not 0")


def _depth_stats(s: Sequence) -> dict[str, Any]:
    """Depth statistics from a handful of evenly spaced frames: enough to spot a wrong unit."""
    n = len(s)
    sampled = sorted({int(round(x)) for x in np.linspace(0, n - 1, min(n, 5))})
    valid = np.concatenate([d[d > 0] for d in (s.depth(i) for i in sampled)])
    stats: dict[str, Any] = {"depth_min_mm": None, "depth_max_mm": None, "depth_median_mm": None}
    if valid.size:
        stats = {
            "depth_min_mm": float(valid.min()),
            "depth_max_mm": float(valid.max()),
            "depth_median_mm": float(np.median(valid)),
        }
    stats["depth_sampled_frames"] = sampled
    return stats


def _summary(s: Sequence, depth_stats: dict[str, Any], deep: bool) -> dict:
    n = len(s)
    centres = s.poses[:, :3, 3]
    return {
        "kind": "sequence",
        "path": str(s.path),
        "frames": n,
        "width": s.width,
        "height": s.height,
        "K": s.K.tolist(),
        "fps": s.fps,
        "duration_s": n / s.fps,
        "path_length_mm": float(np.linalg.norm(np.diff(centres, axis=0), axis=1).sum()) if s.has_poses else None,
        **depth_stats,
        "has_depth": s.has_depth,
        "has_poses": s.has_poses,
        "has_mesh": s.has_mesh,
        "channels": list(s.channels),
        "deep": deep,
    }
