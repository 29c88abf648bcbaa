"""`endosim predict`: a checkpoint's depth and poses for new frames, written as a sequence."""

from __future__ import annotations

from cli import argtypes, checks
from endosim import outputs, resources
from train.options import network_size  # torch-free: the sizes the networks take

__all__ = ["add", "check", "run"]


def add(sub) -> None:
    pr = sub.add_parser("predict", help="run a checkpoint on a video, image folder or sequence", description=(
        "Predict depth and poses with a trained checkpoint and write them as a sequence (format v1) "
        "with a contact sheet OUT/preview.png. Depth is mm for direct/generalized checkpoints and "
        "relative (depth_unit \"relative\") for self-supervised ones; see docs/reconstruction.md."))
    pr.add_argument("--ckpt", required=True, help="RUN/last.pt")
    pr.add_argument("--input", required=True, metavar="SRC", help="video file, image folder or sequence folder")
    pr.add_argument("--out", required=True, help="output sequence folder")
    pr.add_argument("--K", type=argtypes.intrinsics, metavar="FX,FY,CX,CY", help=(
        "pinhole K of the input frames in OpenCV pixels (centre of pixel (u, v) at (u, v))"))
    pr.add_argument("--intrinsics", metavar="FILE", help="COLMAP cameras.txt (one PINHOLE or OPENCV_FISHEYE "
                    "camera) or a sequence's meta.json (K and its camera model), for the input's frame size")
    pr.add_argument("--size", type=argtypes.size, metavar="WxH", help="network size (divisible by 32): centre-crop "
                    "to its aspect, then resize; default the frames' own size")
    pr.add_argument("--device", default="cpu", help="cpu, cuda, cuda:1 ... (default cpu)")
    pr.add_argument("--batch", type=int, default=8, help="frames per forward pass (default 8)")
    pr.add_argument("--every", type=int, default=1, metavar="N", help="keep every N-th frame (default 1)")
    pr.add_argument("--fps", type=float, help="frame rate of an image folder or video (default: the video's, or 30)")
    pr.add_argument("--overwrite", action="store_true", help="replace an existing sequence in --out")
    pr.add_argument("--quiet", action="store_true", help="no progress bar")
    pr.set_defaults(func=run, check=check)


def check(a) -> None:
    checks.path("--ckpt", a.ckpt)
    checks.path("--input", a.input)
    checks.path("--out", a.out)
    checks.finite_intrinsics("--K", a.K)
    checks.int_range("--batch", a.batch, 1, 65536)
    checks.int_range("--every", a.every, 1, 10 ** 9)
    checks.positive("--fps", a.fps)
    network_size("--size", a.size)
    if a.size:
        resources.require_memory(a.batch * a.size[0] * a.size[1] * resources.BYTES_PER_PREDICT_PIXEL,
                                 f"predict at --size {a.size[0]}x{a.size[1]} with --batch {a.batch}")
    checks.check_device("--device", a.device)
    outputs.refuse_unusable(a.out, [a.input, a.ckpt])


def run(args) -> None:
    from train.predict import predict
    r = predict(args.ckpt, args.input, args.out, K=args.K, intrinsics=args.intrinsics, size=args.size,
                device=args.device, batch=args.batch, every=args.every, fps=args.fps,
                overwrite=args.overwrite, progress=not args.quiet)
    unit = "mm" if r.depth_unit == "mm" else "relative (up to scale)"
    print(f"wrote {r.out} (depth {unit}, sheet {r.preview.name}): {r.frames} frames of {r.read} read "
          f"in {r.seconds:.1f} s, {r.frames / r.seconds:.1f} frames/s")
