"""`endosim sfm`: a reference sequence from a sequence's own frames by structure from motion
(real/sfm.py, real/sfm_reference.py), scored against its ground truth when it has some
(train/sfm_report.py). Needs the extra endosim[sfm] (pycolmap)."""

from __future__ import annotations

from cli import checks
from real.options import (
    SFM_DEPTHS,
    SFM_INIT_MIN_TRI_ANGLE_DEG,
    SFM_INSTALL_HINT,
    SFM_MAPPERS,
    SFM_PEAK_THRESHOLD,
    SFM_RPE_STRIDE,
    SFM_SCALES,
)

__all__ = ["add", "check", "run"]


def add(sub) -> None:
    s = sub.add_parser(
        "sfm", help="a reference sequence from a sequence's frames by structure from motion (needs endosim[sfm])",
        description="SIFT features, sequential matching and COLMAP's mapper on SEQ's frames; writes the registered "
                    "frames with their SfM poses and sparse depth as a sequence, and REF/sfm_report.md/.json/.png "
                    f"scoring it against SEQ's true depth and poses when SEQ has them. Needs pycolmap: "
                    f"{SFM_INSTALL_HINT}. docs/sfm.md.")
    s.add_argument("path", metavar="SEQ", help="sequence folder (a render, an import, `import frames`)")
    s.add_argument("--out", required=True, metavar="REF", help="the reference sequence folder to write")
    s.add_argument("--mapper", choices=SFM_MAPPERS, default="incremental",
                   help="incremental (COLMAP, default) or global (GLOMAP: rotation averaging, then positions)")
    scale = s.add_mutually_exclusive_group()
    scale.add_argument("--scale", choices=SFM_SCALES, default=None,
                       help="gt: Sim(3) onto SEQ's true camera centres (the default when SEQ has poses); "
                            "relative: the model's own units, depth_unit relative (the default otherwise)")
    scale.add_argument("--scale-mm", type=float, metavar="MM",
                       help="the known distance in mm between the camera centres of the first and the last "
                            "registered frame: REF in mm")
    s.add_argument("--depth", choices=SFM_DEPTHS, default="sparse",
                   help="sparse (default): each triangulated point's depth at its pixels; dense: plane-sweep "
                        "multi-view stereo fused into REF/mesh.ply, depth ray cast from it (the paper's pipeline; "
                        "minutes on a CPU)")
    s.add_argument("--mvs-planes", type=int, default=48,
                   help="depth planes of the dense sweep, evenly in inverse depth (default 48)")
    s.add_argument("--refine-intrinsics", action="store_true",
                   help="let bundle adjustment refine fx, fy, cx, cy (default: K held at meta.json's)")
    s.add_argument("--init-min-tri-angle", type=float, default=SFM_INIT_MIN_TRI_ANGLE_DEG, metavar="DEG",
                   help=f"the incremental mapper's least triangulation angle of its first pair (default "
                        f"{SFM_INIT_MIN_TRI_ANGLE_DEG:g}; COLMAP's 16 finds none when the scope moves forward)")
    s.add_argument("--overlap", type=int, default=10, help="frames each frame is matched with ahead (default 10)")
    s.add_argument("--max-features", type=int, default=8192, help="SIFT features per frame (default 8192)")
    s.add_argument("--peak-threshold", type=float, default=SFM_PEAK_THRESHOLD, metavar="T",
                   help=f"SIFT's contrast threshold (default COLMAP's {SFM_PEAK_THRESHOLD:.4f}); smooth or small "
                        "frames want less, e.g. 0.002 (docs/sfm.md)")
    s.add_argument("--seed", type=int, default=0, help="COLMAP's random seed (default 0)")
    s.add_argument("--threads", type=int, default=1, help="threads COLMAP may use (default 1: deterministic)")
    s.add_argument("--stride", type=int, default=SFM_RPE_STRIDE,
                   help=f"the frame-to-frame RPE is also scored at this stride (default {SFM_RPE_STRIDE}, the "
                        "converge preset's)")
    s.add_argument("--overwrite", action="store_true",
                   help="replace a REF this command did not make from the same SEQ and options")
    s.set_defaults(func=run, check=check)


def check(a) -> None:
    from endosim import outputs
    checks.path("SEQ", a.path)
    checks.path("--out", a.out)
    checks.positive("--scale-mm", a.scale_mm)
    checks.positive("--init-min-tri-angle", a.init_min_tri_angle)
    checks.int_range("--overlap", a.overlap, 1, 1000)
    checks.int_range("--max-features", a.max_features, 16, 1_000_000)
    checks.positive("--peak-threshold", a.peak_threshold)
    checks.int_range("--seed", a.seed, 0, 2 ** 31 - 1)
    checks.int_range("--threads", a.threads, 1, 1024)
    checks.int_range("--stride", a.stride, 1, 10_000)
    checks.int_range("--mvs-planes", a.mvs_planes, 3, 4096)
    outputs.refuse_unusable(a.out, [a.path])


def run(args) -> None:
    from endosim import format as fmt
    from real.sfm import SfmSettings, load_pycolmap, low_registration_hint
    from real.sfm_reference import Scale, build_reference
    from train.metrics import umeyama
    from train.sfm_report import reason_lines, remove_report, write_report
    load_pycolmap()                                   # one line without it, before any folder is touched
    seq = fmt.read_sequence(args.path)
    if args.scale_mm is not None:
        scale = Scale("mm", args.scale_mm)
    else:
        scale = Scale(args.scale or ("gt" if seq.has_poses else "relative"))
    settings = SfmSettings(mapper=args.mapper, refine_intrinsics=args.refine_intrinsics,
                           init_min_tri_angle_deg=args.init_min_tri_angle, overlap=args.overlap,
                           max_features=args.max_features, peak_threshold=args.peak_threshold, seed=args.seed,
                           threads=args.threads)
    densify = record = None
    if args.depth == "dense":
        from train.mvs import MvsSettings, fused_mesh
        mvs = MvsSettings(planes=args.mvs_planes)
        record = mvs.record()

        def densify(rgbs, poses, K, sparse, progress=None):
            return fused_mesh(rgbs, poses, K, sparse, mvs, progress=progress)
    r = build_reference(args.path, args.out, settings, scale,
                        align=lambda src, dst: umeyama(src, dst, degenerate="minimal"), overwrite=args.overwrite,
                        densify=densify, dense_record=record)
    st = r.stats
    print(f"{args.out}: {len(r.frames)} of {len(seq)} frames registered, {st['points']} points, reprojection "
          f"error {st['mean_reprojection_error_px']:.2f} px; scale {scale.mode} ({r.similarity['scale']:.4g})")
    for line in reason_lines(r.unregistered):
        print(f"  not registered: {line}")
    hint = low_registration_hint(len(r.frames), len(seq), st["median_features"])
    if hint:
        print(f"  {hint}")
    if seq.has_poses or seq.has_depth:
        report = write_report(args.out, args.path, stride=args.stride)
        print(f"  scored against {args.path}: {report['summary']} ({args.out}/sfm_report.md)")
    else:
        remove_report(args.out)
        print(f"  {args.path} has no true depth or poses: nothing to score the reference against")
