"""The argparse types of values several commands take: each turns the text into its value or
says, in one line, what the value must look like."""

from __future__ import annotations

import argparse

__all__ = ["size", "strides", "shard", "intrinsics"]


def size(text: str) -> tuple[int, int]:
    """'288x256' -> (288, 256)."""
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 288x256, got '{text}'") from None
    if w < 8 or h < 8:
        raise argparse.ArgumentTypeError(f"size must be at least 8x8, got '{text}'")
    return w, h


def strides(text: str) -> tuple[int, ...]:
    """'4,4,7' -> (4, 4, 7); 'none' -> () (no warm-up)."""
    if text.strip().lower() == "none":
        return ()
    try:
        values = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"strides must look like 4,4,7 or none, got '{text}'") from None
    if any(s < 1 for s in values):
        raise argparse.ArgumentTypeError(f"strides must be at least 1, got '{text}'")
    return values


def shard(text: str) -> tuple[int, int]:
    """'1/4' -> (1, 4), with 0 <= I < N."""
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"shard must look like I/N (0 <= I < N), got '{text}'") from None
    if not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"shard I/N needs 0 <= I < N, got '{text}'")
    return i, n


def intrinsics(text: str) -> tuple[float, float, float, float]:
    """'fx,fy,cx,cy' -> four floats (their range is checked in cli.checks.finite_intrinsics)."""
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise argparse.ArgumentTypeError(f"intrinsics must look like fx,fy,cx,cy, got '{text}'")
    return values
