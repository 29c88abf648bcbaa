"""`endosim import NAME`: a converted copy of a public dataset, real frames, or (`import colmap`,
also `endosim reference`) reference sequences from a COLMAP model and a mesh. An adapter is
an entry in IMPORTERS (docs/extending.md)."""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from cli import argtypes, checks
from endosim import outputs
from real.options import CAM_PIXELS  # numpy-free: the names only

__all__ = ["Importer", "IMPORTERS", "add_aliases", "add", "check", "run"]


def _converted(args, out: Path) -> str:
    from endosim.validate import validate
    s = validate(out, deep=False)
    K = s["K"]
    return (f"wrote {s['frames']} frames {s['width']}x{s['height']} to {out} (a converted copy of {args.src}); "
            f"fx={K[0][0]:.3f} fy={K[1][1]:.3f} cx={K[0][2]:.2f} cy={K[1][2]:.2f}")


def _import_c3vd(args) -> str:
    from real.c3vd import import_c3vd
    return _converted(args, import_c3vd(args.src, args.out, intrinsics=args.intrinsics, size=args.size,
                                        fps=args.fps, overwrite=args.overwrite, progress=not args.quiet,
                                        keep_lens=args.keep_lens))


def _import_simcol3d(args) -> str:
    from real.simcol3d import import_simcol3d
    return _converted(args, import_simcol3d(args.src, args.out, scene=args.scene, size=args.size, fps=args.fps,
                                            cam_pixels=args.cam_pixels, overwrite=args.overwrite,
                                            progress=not args.quiet))


def _import_scared(args) -> str:
    from real.scared import import_scared
    return _converted(args, import_scared(args.src, args.out, size=args.size, fps=args.fps,
                                          overwrite=args.overwrite, progress=not args.quiet))


def _import_hamlyn(args) -> str:
    from real.hamlyn import import_hamlyn
    return _converted(args, import_hamlyn(args.src, args.out, size=args.size, fps=args.fps,
                                          overwrite=args.overwrite, progress=not args.quiet))


def _import_endoslam(args) -> str:
    from real.endoslam import import_endoslam
    return _converted(args, import_endoslam(args.src, args.out, depth_far=args.depth_far, unit_mm=args.unit_mm,
                                            poses=args.poses, cam=args.cam, size=args.size, fps=args.fps,
                                            overwrite=args.overwrite, progress=not args.quiet))


def _import_frames(args) -> str:
    from real.frames import import_frames
    return _converted(args, import_frames(args.src, args.out, K=args.K, size=args.size, fps=args.fps,
                                          overwrite=args.overwrite, progress=not args.quiet))


def _import_colmap(args) -> str:
    from real.reference import import_reference
    report = import_reference(args.colmap, args.mesh, args.images, args.out, scale=args.scale,
                              fps=args.fps, balance=args.balance, overwrite=args.overwrite,
                              keep_lens=args.keep_lens)
    if report.unregistered:
        shown = ", ".join(report.unregistered[:10]) + (" ..." if len(report.unregistered) > 10 else "")
        print(f"endosim: {len(report.unregistered)} images in {args.images} not registered by COLMAP: "
              f"{shown} (recorded in meta.json)", file=sys.stderr)
    K = report.K
    where = (f"{report.out}" if len(report.parts) == 1 else
             f"{report.out} as {len(report.parts)} parts (split at unregistered images)")
    return (f"wrote {report.frames} frames to {where}; pinhole fx={K[0, 0]:.3f} fy={K[1, 1]:.3f} "
            f"cx={K[0, 2]:.2f} cy={K[1, 2]:.2f}")


def _converted_args(q: argparse.ArgumentParser) -> None:
    """What every dataset-folder importer takes."""
    q.add_argument("src", metavar="SRC", help="the dataset folder (only read)")
    q.add_argument("--out", required=True, help="output sequence folder")
    q.add_argument("--size", type=argtypes.size, metavar="WxH", help="downscale (K follows, depth nearest)")
    q.add_argument("--fps", type=float, default=30.0, help="frame rate for timestamps (default 30: "
                   "the dataset's files carry none)")
    q.add_argument("--overwrite", action="store_true", help="replace an existing sequence in --out")
    q.add_argument("--quiet", action="store_true", help="no progress bar")


def _c3vd_args(q: argparse.ArgumentParser) -> None:
    q.add_argument("--intrinsics", type=argtypes.intrinsics, metavar="FX,FY,CX,CY", help=(
        "pinhole K of the source frames in OpenCV pixels (centre of pixel (u, v) at (u, v)): frames are "
        "copied without undistortion"))
    q.add_argument("--keep-lens", action="store_true", help=(
        "keep the frames as recorded, the omnidirectional model in meta.json, depth as range along each "
        "pixel's ray (docs/optics.md)"))
    _converted_args(q)


def _simcol3d_args(q: argparse.ArgumentParser) -> None:
    q.add_argument("--scene", help="e.g. S1, when SRC is an anatomy folder holding several Frames_* folders")
    q.add_argument("--cam-pixels", choices=CAM_PIXELS, default="corner", help=(
        "origin of cam.txt's cx, cy: 'corner' (default: the top-left image corner, as cx = W/2 of Unity's "
        "centred camera says; shifted by -0.5 to OpenCV) or 'centre' (already OpenCV pixels)"))
    _converted_args(q)


def _endoslam_args(q: argparse.ArgumentParser) -> None:
    q.add_argument("--depth-far", type=float, metavar="UNITS", help=(
        "Unity units that a depth value of 1 stands for (the camera's range); without it the depth is "
        "relative and the poses are left out"))
    q.add_argument("--unit-mm", type=float, metavar="MM", help=(
        "mm per Unity unit (with --depth-far: a metric sequence; without: relative, one unknown factor)"))
    q.add_argument("--poses", metavar="CSV", help="the *position_rotation.csv, when not in SRC or SRC/Poses")
    q.add_argument("--cam", metavar="CAM_TXT", help="cam.txt (K row by row), when not SRC/../Calibration/cam.txt")
    _converted_args(q)


def _frames_args(q: argparse.ArgumentParser) -> None:
    q.add_argument("--K", required=True, type=argtypes.intrinsics, metavar="FX,FY,CX,CY", help=(
        "pinhole K of the images in OpenCV pixels (centre of pixel (u, v) at (u, v)); frames are copied "
        "without undistortion"))
    _converted_args(q)


def _colmap_args(q: argparse.ArgumentParser) -> None:
    q.add_argument("--colmap", required=True, metavar="SPARSE_DIR",
                   help="COLMAP model folder: text (cameras.txt, images.txt) or binary (cameras.bin, images.bin)")
    q.add_argument("--mesh", required=True, metavar="MESH", help="surface mesh (.ply or .obj), reconstruction units")
    q.add_argument("--images", required=True, metavar="IMAGES_DIR", help="COLMAP's image folder")
    q.add_argument("--out", required=True, help="output sequence (or dataset of parts)")
    q.add_argument("--scale", type=float, default=1.0, help="mm per reconstruction unit (default 1)")
    q.add_argument("--fps", type=float, default=30.0, help="frame rate for timestamps (default 30)")
    q.add_argument("--balance", type=float, metavar="B", help=(
        "output pinhole: centred, focal length from 0 (no empty border) to 1 (every raw pixel kept); "
        "default: the camera's own K, or 0 for OPENCV_FISHEYE"))
    q.add_argument("--keep-lens", action="store_true", help=(
        "keep an OPENCV_FISHEYE camera's images as they are: the lens in meta.json, depth as range along "
        "each pixel's ray (docs/optics.md)"))
    q.add_argument("--overwrite", action="store_true", help="replace an existing output")


@dataclass(frozen=True)
class Importer:
    """One `endosim import` adapter: its help, its flags, and the call (which imports the adapter's
    module, so parsing stays light) returning the line to print."""
    help: str
    description: str
    arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], str]


# `endosim import NAME`. A new adapter: its module under real/ and one entry here.
IMPORTERS = {
    "c3vd": Importer(
        "one registered C3VD video folder (NNNN_color.png, NNNN_depth.tiff, pose.txt)",
        "Default: undistort C3VD's omnidirectional camera to a pinhole (f = a0). "
        "--intrinsics copies the frames unresampled with the K you give.", _c3vd_args, _import_c3vd),
    "simcol3d": Importer(
        "one SimCol3D trajectory (a Frames_<scene> folder, or its anatomy folder)",
        "Convert one SimCol3D trajectory into sequence format v1 (a converted copy; the source is only read).",
        _simcol3d_args, _import_simcol3d),
    "scared": Importer(
        "one SCARED keyframe folder (dataset_N/keyframe_M: endoscope_calibration.yaml, point_cloud.obj, data/)",
        "Convert one SCARED keyframe's video: left frames undistorted to the pinhole M1, poses from "
        "frame_data (camera-to-world, world = the keyframe's left camera, mm), depth from the keyframe's "
        "point cloud moved by those poses. Datasets 4 and 5 are flagged (known bad calibration).",
        _converted_args, _import_scared),
    "hamlyn": Importer(
        "one rectified Hamlyn folder (rectifiedNN: image01/, depth01/, intrinsics.txt; Recasens et al.)",
        "Convert one sequence of the rectified Hamlyn split of Endo-Depth-and-Motion (Recasens et al., "
        "RA-L 2021): left frames, stereo depth in mm (saturation 300 mm dropped), no poses.",
        _converted_args, _import_hamlyn),
    "endoslam": Importer(
        "one EndoSLAM UnityCam organ folder (Frames/, Pixelwise Depths/, *position_rotation.csv)",
        "Convert one EndoSLAM Unity sequence. Its depth is relative (0..1) unless --depth-far is given, "
        "metric with --unit-mm too; quaternion poses from VR-Caps' RecordMotion.cs file.",
        _endoslam_args, _import_endoslam),
    "frames": Importer(
        "a folder of real images (png/jpg, in name order) without depth or poses",
        "Copy the images of SRC (natural name order) into a sequence that declares no depth and no "
        "poses (meta.json \"depth\": \"none\", \"poses\": \"none\"): for self-supervised training, "
        "info and preview.", _frames_args, _import_frames),
    "colmap": Importer(
        "reference sequences from a COLMAP model and a mesh",
        "Undistort the images COLMAP registered to a pinhole, render their z-depth from the mesh, "
        "and write sequence format v1 (poses camera-to-world, mm). Unregistered images are "
        "reported and split the output into OUT/part_01, OUT/part_02, ...", _colmap_args, _import_colmap),
}
# Verbs that are aliases of an importer: `endosim reference ...` is `endosim import colmap ...`.
ALIASES = {"reference": "colmap"}


def add_aliases(sub) -> None:
    """The alias verbs (ALIASES), each the same as its `import NAME`."""
    for alias, name in ALIASES.items():
        q = sub.add_parser(alias, help=f"the same as `import {name}`: {IMPORTERS[name].help}",
                           description=IMPORTERS[name].description)
        IMPORTERS[name].arguments(q)
        q.set_defaults(func=run, check=check, dataset=name)


def add(sub) -> None:
    imp = sub.add_parser("import", help="convert a public endoscopy dataset into sequence format v1",
                         description="Read a public dataset in its own layout and write a converted COPY "
                         "in sequence format v1 (mm, OpenCV axes, camera-to-world); the source is only read.")
    isub = imp.add_subparsers(dest="dataset", required=True, metavar="DATASET")
    for name, importer in IMPORTERS.items():
        q = isub.add_parser(name, help=importer.help, description=importer.description)
        importer.arguments(q)
        q.set_defaults(func=run, check=check)


def check(a) -> None:
    if a.dataset == "colmap":          # `import colmap`, also called as the `reference` verb
        return _check_colmap(a)
    checks.path("SRC", a.src)
    checks.path("--out", a.out)
    checks.positive("--fps", a.fps)
    checks.finite_intrinsics("--K", getattr(a, "K", None))
    checks.finite_intrinsics("--intrinsics", getattr(a, "intrinsics", None))
    outputs.refuse_unusable(a.out, [a.src])


def _check_colmap(a) -> None:
    checks.path("--out", a.out)
    outputs.refuse_unusable(a.out, [a.colmap, a.mesh, a.images])
    checks.positive("--scale", a.scale)
    checks.positive("--fps", a.fps)
    checks.unit_interval("--balance", a.balance)


def run(args) -> None:
    print(IMPORTERS[args.dataset].run(args))
