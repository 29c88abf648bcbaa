"""The `endosim` command. Each subcommand parses its flags, builds a config, and calls one
library function; heavy modules (mitsuba, torch) are imported inside the subcommand that needs
them. Errors the user can act on are printed as one line and exit with code 1."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import time
from pathlib import Path

from dataclasses import dataclass
from typing import Callable

from endosim import EndosimError, ParameterError, checks, interrupts
from train.methods import METHODS, VARIANTS, parse_variants   # torch-free: the names only


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 288x256, got '{text}'") from None
    if w < 8 or h < 8:
        raise argparse.ArgumentTypeError(f"size must be at least 8x8, got '{text}'")
    return w, h


def _strides(text: str) -> tuple[int, ...]:
    """'4,4,7' -> (4, 4, 7); 'none' -> () (no warm-up)."""
    if text.strip().lower() == "none":
        return ()
    try:
        strides = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"strides must look like 4,4,7 or none, got '{text}'") from None
    if any(s < 1 for s in strides):
        raise argparse.ArgumentTypeError(f"strides must be at least 1, got '{text}'")
    return strides


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"shard must look like I/N (0 <= I < N), got '{text}'") from None
    if not 0 <= i < n:
        raise argparse.ArgumentTypeError(f"shard I/N needs 0 <= I < N, got '{text}'")
    return i, n


def _scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", default="stomach",
                   help="preset name (stomach, stomach_flat, ...) or path to a .toml scene file")
    p.add_argument("--size", type=_size, metavar="WxH", help="image size, e.g. 288x256 (scene default)")
    p.add_argument("--spp", type=int, metavar="N", help="samples per pixel (scene default)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing sequence made with a different config")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--channels", metavar="LIST", default="",
                   help="optional ground truth to write too, comma-separated: normals, flow, occlusion "
                        "(docs/channels.md)")


def _scene_config(args):
    from endosim import config
    changes = {}
    if args.size:
        changes["camera"] = {"width": args.size[0], "height": args.size[1]}
    if args.spp is not None:
        changes["render"] = {"spp": args.spp}
    # the memory estimate once, at the sizes the job runs at (not the scene's own camera)
    cfg = config.load(args.scene, memory=not changes)
    return config.override(cfg, changes) if changes else cfg


def cmd_render(args) -> None:
    from endosim import config
    from sim.generate import generate_sequence
    cfg = _scene_config(args)
    out = Path(args.out or f"out/{cfg.name}_seed{args.seed}")
    with config.naming_scene(args.scene):
        report = generate_sequence(cfg, args.seed, out, args.n, overwrite=args.overwrite,
                                   progress=not args.quiet, channels=checks.parse_channels(args.channels))
    print(_report_line(report))


def _report_line(r) -> str:
    if r.rendered == 0:
        return f"{r.path}: already complete ({r.frames} frames), nothing to do"
    resumed = f", resumed: {r.frames - r.rendered} were there" if r.rendered < r.frames else ""
    return (f"wrote {r.rendered} frames to {r.path} in {r.seconds:.1f} s "
            f"({r.rendered / r.seconds:.1f} frames/s, {r.variant}{resumed})")


def cmd_dataset(args) -> None:
    from endosim import config
    cfg = _scene_config(args)
    with config.naming_scene(args.scene):
        _render_dataset(args, cfg)


def _render_dataset(args, cfg) -> None:
    from sim.dataset import generate_dataset
    for report in generate_dataset(cfg, Path(args.out), args.subjects, args.n, seed=args.seed,
                                   workers=args.workers, shard=args.shard,
                                   overwrite=args.overwrite, progress=not args.quiet,
                                   channels=checks.parse_channels(args.channels)):
        print(_report_line(report), flush=True)


def cmd_info(args) -> None:
    from endosim import format as fmt
    from endosim.motion import format_statistics, motion_statistics
    summary = fmt.validate(args.path, deep=not args.shallow)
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


def cmd_preview(args) -> None:
    from endosim.preview import contact_sheet
    path = contact_sheet(args.path, args.output, frames=args.frames)
    print(f"wrote {path}")


def cmd_check(args) -> None:
    from real.check import check_sequence, failed_checks, load_checkable, report_text, write_report
    out = Path(args.out)            # the default is set where --out is claimed (endosim.checks)
    load_checkable(args.path)       # before any work
    result = check_sequence(args.path)
    print(report_text(result))
    files = write_report(result, out, overwrite=True)     # the claim decided whose --out it is
    print("wrote " + ", ".join(str(f) for f in files))
    if args.strict and failed_checks(result):
        raise EndosimError(f"not every check is consistent (--strict): {', '.join(failed_checks(result))}")


def cmd_export_colmap(args) -> None:
    from real.colmap import export_sequence
    out = export_sequence(args.path, args.out)
    print(f"wrote {out}/cameras.txt, images.txt, points3D.txt (images: {Path(args.path) / 'rgb'})")


def _intrinsics(text: str) -> tuple[float, float, float, float]:
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise argparse.ArgumentTypeError(f"intrinsics must look like fx,fy,cx,cy, got '{text}'")
    return values


def _converted(args, out: Path) -> str:
    from endosim import format as fmt
    s = fmt.validate(out, deep=False)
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
    q.add_argument("--size", type=_size, metavar="WxH", help="downscale (K follows, depth nearest)")
    q.add_argument("--fps", type=float, default=30.0, help="frame rate for timestamps (default 30: "
                   "the dataset's files carry none)")
    q.add_argument("--overwrite", action="store_true", help="replace an existing sequence in --out")
    q.add_argument("--quiet", action="store_true", help="no progress bar")


def _c3vd_args(q: argparse.ArgumentParser) -> None:
    q.add_argument("--intrinsics", type=_intrinsics, metavar="FX,FY,CX,CY", help=(
        "pinhole K of the source frames in OpenCV pixels (centre of pixel (u, v) at (u, v)): frames are "
        "copied without undistortion"))
    q.add_argument("--keep-lens", action="store_true", help=(
        "keep the frames as recorded, the omnidirectional model in meta.json, depth as range along each "
        "pixel's ray (docs/optics.md)"))
    _converted_args(q)


def _simcol3d_args(q: argparse.ArgumentParser) -> None:
    q.add_argument("--scene", help="e.g. S1, when SRC is an anatomy folder holding several Frames_* folders")
    q.add_argument("--cam-pixels", choices=["corner", "centre"], default="corner", help=(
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
    q.add_argument("--K", required=True, type=_intrinsics, metavar="FX,FY,CX,CY", help=(
        "pinhole K of the images in OpenCV pixels (centre of pixel (u, v) at (u, v)); frames are copied "
        "without undistortion"))
    _converted_args(q)


def _colmap_args(q: argparse.ArgumentParser) -> None:
    q.add_argument("--colmap", required=True, metavar="SPARSE_DIR", help="COLMAP model folder: text (cameras.txt, images.txt) or binary (cameras.bin, images.bin)")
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
# Old verbs kept working: `endosim reference ...` is `endosim import colmap ...`.
ALIASES = {"reference": "colmap"}


def cmd_import(args) -> None:
    print(IMPORTERS[args.dataset].run(args))


def _weights(pairs: list[str] | None):
    """['gamma=30', 'theta=160'] -> LossWeights with those changed (the paper's defaults else)."""
    from train.losses import LossWeights
    changes = checks.parse_weights(pairs)
    return LossWeights(**changes) if changes else None


# train's flags -> the TrainConfig fields they set: what --resume must find unchanged
TRAIN_FLAG_FIELDS = {"lr": ("lr",), "batch_size": ("batch_size",), "weight": ("weights",),
                     "size": ("width", "height"), "channels": ("channels",), "seed": ("seed",),
                     "stride": ("stride",), "stride_warmup": ("stride_warmup",), "steps_per_epoch": ("steps_per_epoch",), "light": ("light",),
                     "pretrained": ("pretrained",), "val": ("val",), "val_every": ("val_every",)}


def cmd_train(args) -> None:
    from train.trainer import make_config, train
    cfg = make_config(args.method, args.data, args.preset, epochs=args.epochs, weights=_weights(args.weight),
                      batch_size=args.batch_size, lr=args.lr, channels=args.channels,
                      seed=args.seed, stride=args.stride, stride_warmup=args.stride_warmup,
                      pretrained=args.pretrained,
                      steps_per_epoch=args.steps_per_epoch, light=args.light,
                      val=tuple(args.val) if args.val else None, val_every=args.val_every,
                      **({"width": args.size[0], "height": args.size[1]} if args.size else {}))
    given = {"--" + flag.replace("_", "-"): fields for flag, fields in TRAIN_FLAG_FIELDS.items()
             if getattr(args, flag) is not None}
    t0 = time.perf_counter()
    summary = train(cfg, args.out, resume=args.resume, device=args.device, progress=not args.quiet, given=given)
    print(f"trained {args.method} for {summary['epochs']} epochs ({summary['steps']} steps) in "
          f"{time.perf_counter() - t0:.0f} s: {args.out}/last.pt, log.jsonl, losses.png"
          f"{', val.csv, curves.png' if (Path(args.out) / 'val.csv').is_file() else ''}; "
          f"last loss {summary['terms'].get('total', float('nan')):.4f}")


def cmd_eval(args) -> None:
    from train.evaluate import evaluate
    from train.protocols import TABLE_KEYS, resolve
    protocol = resolve(args.protocol, args.scaling)        # a conflict is an error before any work
    results = evaluate(args.ckpt, args.data, args.out, protocol=protocol, half_fov_deg=args.half_fov_deg)
    if results.get("camera_note"):
        print(results["camera_note"])
    depth_keys, pose_keys = TABLE_KEYS[protocol]
    for name, r in results["sequences"].items():
        d, p = r["depth"], r["pose"]
        if protocol == "paper":
            print(f"{name}: a1 {d['a1']:.3f}, rel {d['rel_mean']:.3f}; rot {p['rot_mean']:.4f}, "
                  f"trans {p['trans_mean']:.2f} mm; rpe rot {p['rpe_rot_mean']:.3f} deg")
        else:
            print(f"{name} ({protocol}): " + ", ".join(f"{k} {d[k]:.4g}" for k in depth_keys) + "; "
                  + ", ".join(f"{k} {p[k]:.4g}" for k in pose_keys))
    print(f"wrote {args.out}/metrics.json, metrics.md and figures; "
          f"inference {results['inference_fps']:.1f} frames/s (depth + pose)")


def cmd_ablate(args) -> None:
    variants = parse_variants(args.methods) if args.methods is not None else None   # before torch
    from train.ablate import ablate
    path = ablate(args.out, args.preset, seed=args.seed, variants=variants, seeds=args.seeds,
                  progress=not args.quiet, train_data=args.train, test_data=args.test, val_data=args.val)
    print(f"wrote {path}")


def cmd_compare(args) -> None:
    from train.compare import compare, compare_markdown, forest_plot, read_ablation
    names = args.names.split(",") if args.names else [args.a, args.b]
    records = compare(read_ablation(args.a), read_ablation(args.b))
    print(compare_markdown(records, *names), end="")
    if args.figure:
        forest_plot(records, *names, args.figure)
        print(f"wrote {args.figure}")


def cmd_vo(args) -> None:
    from train.evaluate import evaluate_vo
    results = evaluate_vo(args.data, args.out)
    for name, r in results["sequences"].items():
        p = r["pose"]
        print(f"{name}: tracked {p['tracked']:.1%} of steps; rot {p['rot_mean']:.4f}, "
              f"trans {p['trans_mean']:.2f} mm")
    print(f"wrote {args.out}/metrics.json, metrics.md and trajectory figures")


def cmd_predict(args) -> None:
    from train.predict import predict
    r = predict(args.ckpt, args.input, args.out, K=args.K, intrinsics=args.intrinsics, size=args.size,
                device=args.device, batch=args.batch, every=args.every, fps=args.fps,
                overwrite=args.overwrite, progress=not args.quiet)
    unit = "mm" if r.depth_unit == "mm" else "relative (up to scale)"
    print(f"wrote {r.out} (depth {unit}, sheet {r.preview.name}): {r.frames} frames of {r.read} read "
          f"in {r.seconds:.1f} s, {r.frames / r.seconds:.1f} frames/s")


def cmd_fuse(args) -> None:
    from train.fuse import fuse
    r = fuse(args.data, args.out, voxel=args.voxel_mm, trunc=args.trunc_mm, reference=args.reference,
             device=args.device, align=args.align)
    line = (f"wrote {args.out}/mesh.ply ({r['vertices']} vertices, {r['triangles']} triangles) "
            f"from {r['frames']} frames in {r['seconds']:.1f} s")
    if r.get("alignment"):
        a = r["alignment"]
        line += (f"; Sim(3)-aligned to the reference, scale {a['scale']:.4f}" if a["align"] == "sim3"
                 else f"; SE(3)-aligned to the reference (scale kept), rmse {a['rmse_mm']:.2f} mm")
    if "score" in r:
        s = r["score"]
        f = "/".join(f"{s['fscore'][k]['f']:.3f}" for k in ("1mm", "2mm", "5mm"))
        line += (f"; F-score at 1/2/5 mm {f}, accuracy median {s['accuracy_median_mm']:.2f} mm, "
                 f"completeness median {s['completeness_median_mm']:.2f} mm (recon.json, recon.png)")
    print(line)


# A library parameter whose flag has another name (the library says "frames", render's flag is --n).
FLAG_OF = {"frames": "n", "voxel": "voxel_mm", "trunc": "trunc_mm"}


def _flag(args: argparse.Namespace, parameter: str) -> str:
    """The flag of this command that set ``parameter`` (the parameter's name if none did)."""
    for dest in (parameter, FLAG_OF.get(parameter)):
        if dest and dest in vars(args):
            return "--" + dest.replace("_", "-")
    return parameter


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="endosim", description=(
        "Synthetic endoscope sequences of a procedural stomach with exact depth, pose and intrinsics."))
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("render", help="render one sequence", description=(
        "Render one sequence (sequence format v1). Re-running the same command resumes an "
        "interrupted render; a folder made with another config is refused unless --overwrite."))
    r.add_argument("--n", type=int, default=500, help="number of frames (default 500)")
    r.add_argument("--out", help="output folder (default out/<scene>_seed<seed>)")
    r.add_argument("--seed", type=int, default=1, help="subject and trajectory seed (default 1)")
    _scene_args(r)
    r.set_defaults(func=cmd_render)

    d = sub.add_parser("dataset", help="render one sequence per subject", description=(
        "Render subject_1 ... subject_K, each a different stomach (seed + k). With --shard I/N "
        "only subjects k with (k - 1) %% N == I are rendered, so N array jobs running the same "
        "command build one dataset without coordination."))
    d.add_argument("--subjects", type=int, default=6, help="number of subjects (default 6)")
    d.add_argument("--n", type=int, default=500, help="frames per subject (default 500)")
    d.add_argument("--out", required=True, help="dataset folder")
    d.add_argument("--seed", type=int, default=0, help="subject k gets seed + k (default 0)")
    d.add_argument("--workers", type=int, default=1, help="parallel render processes (default 1)")
    d.add_argument("--shard", type=_shard, metavar="I/N", help="render only shard I of N (0-based)")
    _scene_args(d)
    d.set_defaults(func=cmd_dataset)

    i = sub.add_parser("info", help="validate a sequence or dataset and summarise it")
    i.add_argument("path")
    i.add_argument("--shallow", action="store_true", help="check meta and poses only, open no frame")
    i.set_defaults(func=cmd_info)

    t = sub.add_parser("train", help="train depth and pose networks with one of the paper's losses",
                       description="Train the depth and pose networks with the self-supervised, "
                       "direct or generalized loss. A checkpoint per epoch (RUN/last.pt); --resume continues.")
    t.add_argument("--method", required=True, choices=METHODS)
    t.add_argument("--data", required=True, nargs="+", help="sequence or dataset folders")
    t.add_argument("--out", required=True, help="run folder")
    t.add_argument("--preset", default="paper", choices=["paper", "converge", "medium", "small", "smoke"])
    t.add_argument("--resume", action="store_true", help="continue RUN/last.pt")
    t.add_argument("--epochs", type=int)
    t.add_argument("--steps-per-epoch", type=int, help="0 = the whole dataset")
    t.add_argument("--batch-size", type=int)
    t.add_argument("--lr", type=float)
    t.add_argument("--size", type=_size, metavar="WxH", help="training size, divisible by 32")
    t.add_argument("--channels", choices=["red", "gray", "rgb"], help="network input (default red)")
    t.add_argument("--stride", type=int, help="sources at t - stride and t + stride (default 1)")
    t.add_argument("--stride-warmup", type=_strides, metavar="S,S,...", help="a stride curriculum: the "
                   "strides of the first epochs, one each, before --stride (e.g. 4,4,7,7,10; 'none': no "
                   "warm-up; default: the preset's)")
    t.add_argument("--pretrained", metavar="FILE", help="local torchvision ResNet-18 state_dict")
    t.add_argument("--weight", action="append", metavar="NAME=VALUE",
                   help="change a loss constant: alpha, smoothness (lambda), gamma, psi, zeta, theta")
    t.add_argument("--light", choices=["off", "known", "learned"],
                   help="light-aware photometric terms (docs/light.md): off (default, the paper), "
                   "known (the spotlight in the data's meta.json), learned (fit its profile)")
    t.add_argument("--val", metavar="DIR", nargs="+", help="validation sequence or dataset folders (with "
                   "depth and poses): learning curves in RUN/val.csv and RUN/curves.png (docs/ablation.md)")
    t.add_argument("--val-every", type=int, metavar="N", help="score --val every N steps and after the "
                   "last (default: a quarter of an epoch)")
    t.add_argument("--seed", type=int)
    t.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:1 ...")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("eval", help="score a checkpoint as the paper does (Tables I and II, figures)")
    e.add_argument("--ckpt", required=True, help="RUN/last.pt")
    e.add_argument("--data", required=True, nargs="+", help="sequence or dataset folders")
    e.add_argument("--out", required=True, help="folder for metrics.json, metrics.md and figures")
    e.add_argument("--protocol", choices=["paper", "monodepth2", "scale-shift", "simcol3d"], help=(
        "how depth and pose are aligned and scored (docs/protocols.md): paper (default: one scale per "
        "sequence, APE over 150-frame groups), monodepth2 (per-frame median scaling, 150 mm cap, 5-frame "
        "ATE), scale-shift (per-frame scale and shift of inverse depth, as MiDaS), simcol3d (the "
        "SimCol3D challenge's metrics: median ATE and RTE)"))
    e.add_argument("--scaling", choices=["sequence", "median"], help=(
        "former name of --protocol: sequence = paper, median = monodepth2"))
    e.add_argument("--half-fov-deg", type=float, default=50.0, metavar="DEG", help=(
        "on a wide-angle test sequence, also score depth inside and outside this angle off the axis "
        "(default 50: the half field of view of the default 100-degree pinhole; docs/optics.md)"))
    e.add_argument("--overwrite", action="store_true", help="replace the files this command writes in an --out that holds something else (its own "
                   "earlier output of the same input is replaced without it)")
    e.set_defaults(func=cmd_eval)

    a = sub.add_parser("ablate", help="the paper's ablation: render subjects, train every method, tables")
    a.add_argument("--out", required=True)
    a.add_argument("--preset", default="small", choices=["paper", "converge", "medium", "small", "smoke"])
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--seeds", type=int, default=1, help="train every method this many times, with "
                   "seeds --seed, --seed+1, ...; tables give mean ± std, verdicts bootstrap over them")
    a.add_argument("--train", metavar="DIR", nargs="+", help="train on these sequence or dataset "
                   "folders instead of rendering the paper's subjects (needs --test)")
    a.add_argument("--test", metavar="DIR", nargs="+", help="test sets (each a sequence or dataset)")
    a.add_argument("--val", metavar="DIR", nargs="+", help="with --train: validation sequence or dataset "
                   "folders for every run's learning curve (the paper's split renders subject 7)")
    a.add_argument("--methods", metavar="LIST", help="only these rows, comma-separated, e.g. "
                   f"direct,generalized (default: all of {', '.join(VARIANTS)}; the +light rows only "
                   "on spotlit training data); rows added later to the same --out reuse the finished ones")
    a.add_argument("--quiet", action="store_true")
    a.set_defaults(func=cmd_ablate)

    cp = sub.add_parser("compare", help="two ablations side by side: does a change of data or code change each row?",
                        description=(
        "For every learned row both ablations ran, on the same test sequences (their geometry: "
        "a new look, lens or code on the same subjects), the difference B - A in depth a1 and "
        "rotation error over the seeds both ran, with a paired 95 % bootstrap interval and a "
        "verdict; a Markdown table on standard output (docs/results.md)."))
    cp.add_argument("a", metavar="A", help="an `endosim ablate` --out folder, or its kept evaluations")
    cp.add_argument("b", metavar="B", help="the other one")
    cp.add_argument("--names", metavar="A,B", help="what the table calls them (default: the folders)")
    cp.add_argument("--figure", metavar="FILE.png", help="also draw the differences and intervals, a panel per metric")
    cp.add_argument("--overwrite", action="store_true", help="replace a --figure file this command did not make from A and B")
    cp.set_defaults(func=cmd_compare)

    o = sub.add_parser("vo", help="the classical visual-odometry baseline (OpenCV), scored as Table II")
    o.add_argument("--data", required=True, nargs="+", help="sequence or dataset folders")
    o.add_argument("--out", required=True, help="folder for metrics.json, metrics.md and figures")
    o.add_argument("--overwrite", action="store_true", help="replace the files this command writes in an --out that holds something else (its own "
                   "earlier output of the same input is replaced without it)")
    o.set_defaults(func=cmd_vo)

    pr = sub.add_parser("predict", help="run a checkpoint on a video, image folder or sequence", description=(
        "Predict depth and poses with a trained checkpoint and write them as a sequence (format v1) "
        "with a contact sheet OUT/preview.png. Depth is mm for direct/generalized checkpoints and "
        "relative (depth_unit \"relative\") for self-supervised ones; see docs/reconstruction.md."))
    pr.add_argument("--ckpt", required=True, help="RUN/last.pt")
    pr.add_argument("--input", required=True, metavar="SRC", help="video file, image folder or sequence folder")
    pr.add_argument("--out", required=True, help="output sequence folder")
    pr.add_argument("--K", type=_intrinsics, metavar="FX,FY,CX,CY", help=(
        "pinhole K of the input frames in OpenCV pixels (centre of pixel (u, v) at (u, v))"))
    pr.add_argument("--intrinsics", metavar="FILE", help="COLMAP cameras.txt (one PINHOLE or OPENCV_FISHEYE "
                    "camera) or a sequence's meta.json (K and its camera model), for the input's frame size")
    pr.add_argument("--size", type=_size, metavar="WxH", help="network size (divisible by 32): centre-crop "
                    "to its aspect, then resize; default the frames' own size")
    pr.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1 ... (default cpu)")
    pr.add_argument("--batch", type=int, default=8, help="frames per forward pass (default 8)")
    pr.add_argument("--every", type=int, default=1, metavar="N", help="keep every N-th frame (default 1)")
    pr.add_argument("--fps", type=float, help="frame rate of an image folder or video (default: the video's, or 30)")
    pr.add_argument("--overwrite", action="store_true", help="replace an existing sequence in --out")
    pr.add_argument("--quiet", action="store_true", help="no progress bar")
    pr.set_defaults(func=cmd_predict)

    fu = sub.add_parser("fuse", help="TSDF fusion of a sequence's depth and poses into a mesh, scored", description=(
        "Fuse depth and poses into OUT/mesh.ply (projective TSDF, surface nets). With the simulator's "
        "mesh.ply (or a predicted sequence's reference) also OUT/recon.json (accuracy, completeness, "
        "F-score at 1, 2, 5 mm over the seen surface) and OUT/recon.png; see docs/reconstruction.md."))
    fu.add_argument("--data", required=True, metavar="SEQ", help="sequence folder (rendered or predicted)")
    fu.add_argument("--out", required=True, help="folder for mesh.ply, recon.json, recon.png")
    fu.add_argument("--voxel-mm", type=float, default=1.0, help="voxel size in mm (default 1)")
    fu.add_argument("--trunc-mm", type=float, help="truncation distance in mm (default 3 voxels)")
    fu.add_argument("--reference", metavar="SEQ", help="sequence with the true poses (and mesh.ply) to "
                    "align a predicted sequence to (default: its meta.json source.predicted_by.reference)")
    fu.add_argument("--align", choices=("sim3", "se3"), default="sim3",
                    help="how a predicted sequence is aligned to its reference: sim3 (default: scale, "
                    "rotation, translation) or se3 (no scale: a metric prediction's scale error is scored)")
    fu.add_argument("--device", default="cpu", help="cpu, cuda, ... (default cpu)")
    fu.add_argument("--overwrite", action="store_true", help="replace the files this command writes in an --out that holds something else (its own "
                   "earlier output of the same input is replaced without it)")
    fu.set_defaults(func=cmd_fuse)

    v = sub.add_parser("preview", help="contact sheet of frames beside colour-mapped depth")
    v.add_argument("path", help="sequence folder")
    v.add_argument("-o", "--output", default="sheet.png", help="PNG to write (default sheet.png)")
    v.add_argument("--frames", type=int, default=6, help="frames on the sheet (default 6)")
    v.add_argument("--overwrite", action="store_true", help="replace an -o file this command did not make from this sequence")
    v.set_defaults(func=cmd_preview)

    ck = sub.add_parser("check", help="ground-truth self-consistency of a sequence: warp, depth, RGB/depth alignment",
                        description=(
        "Check that a sequence's depth, poses, K and images agree (docs/check.md): the photometric warp "
        "error at the true depth and pose for gaps 1, 2, 4 against +-1 px, +-1 deg, +-1 mm perturbations; "
        "depth consistency between frames and the reading of K and poses it prefers (transposed or "
        "inverse poses, half-pixel centre, swapped fx/fy, focal +-5 %%); the offset between depth and "
        "image edges. One verdict per check: consistent, suspect (...) or inconsistent (...)."))
    ck.add_argument("path", metavar="SEQ", help="sequence folder with depth (mm) and poses")
    ck.add_argument("--out", help="folder for check.json, check.txt, check.png (default ./check_<SEQ name>)")
    ck.add_argument("--overwrite", action="store_true", help="replace the report files in an --out that holds something else than this check's own "
                    "earlier report of SEQ (that one is replaced without it)")
    ck.add_argument("--strict", action="store_true", help="exit 1 unless every check is consistent (one not checked fails it too)")
    ck.set_defaults(func=cmd_check)

    for alias, name in ALIASES.items():
        q = sub.add_parser(alias, help=f"the same as `import {name}`: {IMPORTERS[name].help}",
                           description=IMPORTERS[name].description)
        IMPORTERS[name].arguments(q)
        q.set_defaults(func=cmd_import, dataset=name)

    x = sub.add_parser("export-colmap", help="write a sequence as a COLMAP text model")
    x.add_argument("path", help="sequence folder")
    x.add_argument("--out", required=True, help="folder for cameras.txt, images.txt, points3D.txt")
    x.add_argument("--overwrite", action="store_true", help="replace the files this command writes in an --out that holds something else (its own "
                   "earlier output of the same input is replaced without it)")
    x.set_defaults(func=cmd_export_colmap)

    imp = sub.add_parser("import", help="convert a public endoscopy dataset into sequence format v1",
                         description="Read a public dataset in its own layout and write a converted COPY "
                         "in sequence format v1 (mm, OpenCV axes, camera-to-world); the source is only read.")
    isub = imp.add_subparsers(dest="dataset", required=True, metavar="DATASET")
    for name, importer in IMPORTERS.items():
        q = isub.add_parser(name, help=importer.help, description=importer.description)
        importer.arguments(q)
        q.set_defaults(func=cmd_import)
    return p


# Ctrl-C before the command line is parsed (after it, _resume_hint says what to run)
INTERRUPTED = "endosim: interrupted; run the same command again to resume"


def _resume_hint(args: argparse.Namespace) -> str:
    """What to run after Ctrl-C. A training run continues only when asked (--resume), so that a
    new run never silently picks up an old one's checkpoint; every other command resumes, or
    replaces its own output, when run again as it was."""
    if args.command == "train" and not args.resume and (Path(args.out) / "last.pt").is_file():
        return f"run the same command with --resume to continue from {Path(args.out) / 'last.pt'}"
    return "run the same command again to resume"


def main(argv: list[str] | None = None) -> int:
    """The command line (``argv``, or sys.argv when None) -> exit status. A Ctrl-C anywhere in
    it, parsing included, is exit 130 with the one-line hint. Run as the program (argv None),
    SIGINT is ignored once the command's work is done: the interpreter's exit (drjit's and
    torch's teardown) runs after Python has put SIGINT back to its default action, and a
    Ctrl-C there killed the finished command by the signal, with no message."""
    try:
        code = _main(argv)
    except KeyboardInterrupt:
        print(INTERRUPTED, file=sys.stderr)
        code = 130
    if argv is None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)    # Python's exit leaves SIG_IGN as it is
        interrupts.stage("exit")
    return code


def _main(argv: list[str] | None) -> int:
    interrupts.stage("parse")
    parser = build_parser()
    args = parser.parse_args(checks.join_negative_values(sys.argv[1:] if argv is None else argv, parser))
    try:
        claims = checks.check_arguments(args)   # every value in its range, outputs claimed: before any work
        with contextlib.ExitStack() as stack:
            for claim in claims:
                stack.enter_context(claim)      # marks the output as this command's (endosim.outputs)
            args.func(args)
        sys.stdout.flush()                # a reader that has gone (info | head) shows up here
    except BrokenPipeError:
        # stdout was closed: end quietly, with the status of a program SIGPIPE ended, and keep
        # the interpreter's own flush at exit from failing again
        with contextlib.suppress(OSError, ValueError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    except ParameterError as e:
        print(f"endosim: error: {e.naming(_flag(args, e.parameter))}", file=sys.stderr)
        return 1
    except EndosimError as e:
        print(f"endosim: error: {' '.join(str(e).split())}", file=sys.stderr)   # always one line
        return 1
    except OSError as e:
        where = f"{e.filename}: " if e.filename else ""
        print(f"endosim: error: {where}{e.strerror or e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"endosim: interrupted; {_resume_hint(args)}", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
