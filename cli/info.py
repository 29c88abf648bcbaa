"""`endosim info`: validate a sequence or dataset and summarise it, with its motion statistics."""

from __future__ import annotations

from pathlib import Path

from cli import checks

__all__ = ["add", "check", "run"]


def add(sub) -> None:
    i = sub.add_parser("info", help="validate a sequence or dataset and summarise it")
    i.add_argument("path")
    i.add_argument("--shallow", action="store_true", help="check meta and poses only, open no frame")
    i.set_defaults(func=run, check=check)


def check(a) -> None:
    checks.path("path", a.path)        # "" would read the current folder


def run(args) -> None:
    from endosim import format as fmt
    from endosim.motion import format_statistics, motion_statistics
    from endosim.validate import validate
    summary = validate(args.path, deep=not args.shallow)
    if summary["kind"] == "dataset":
        print(f"{summary['path']}: dataset of {summary['count']} sequences, {summary['frames']} frames, valid")
        for name, s in summary["sequences"].items():
            print("  " + _sequence_line(name, s))
        folders = [Path(args.path) / name for name in summary["sequences"]]
    else:
        print(f"{summary['path']}: valid")
        print("  " + _sequence_line(Path(summary["path"]).name, summary))
        K = summary["K"]
        print(f"  K: fx={K[0][0]:.3f} fy={K[1][1]:.3f} cx={K[0][2]:.2f} cy={K[1][2]:.2f}; "
              f"mesh.ply: {'yes' if summary['has_mesh'] else 'no'}"
              + (f"; channels: {', '.join(summary['channels'])}" if summary.get("channels") else ""))
        folders = [Path(args.path)]
    # how the camera moves, pooled over every sequence with poses (endosim/motion.py says how)
    posed = [f for f in folders if not fmt.declares_no_poses(fmt.read_meta(f))]
    if posed:
        stats = motion_statistics([fmt.read_poses(f / fmt.POSES_FILE)[1] for f in posed])
        for line in format_statistics(stats):
            print("  " + line)


def _sequence_line(name: str, s: dict) -> str:
    depth = ""
    if s.get("has_depth") is False:
        depth = ", no depth"
    elif s.get("depth_median_mm") is not None:
        depth = (f", depth {s['depth_min_mm']:.1f}-{s['depth_max_mm']:.1f} mm "
                 f"(median {s['depth_median_mm']:.1f})")
    path = ("no poses" if s.get("path_length_mm") is None
            else f"camera path {s['path_length_mm']:.0f} mm")
    return (f"{name}: {s['frames']} frames {s['width']}x{s['height']} at {s['fps']:g} fps "
            f"({s['duration_s']:.1f} s), {path}{depth}")
