"""`endosim fuse`: TSDF fusion of a sequence's depth and poses into a mesh, scored when the
true surface is known."""

from __future__ import annotations

from cli import checks
from endosim import outputs
from train.options import ALIGNMENTS  # torch-free: the names only

__all__ = ["add", "check", "run"]


def add(sub) -> None:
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
    fu.add_argument("--align", choices=ALIGNMENTS, default="sim3",
                    help="how a predicted sequence is aligned to its reference: sim3 (default: scale, "
                    "rotation, translation) or se3 (no scale: a metric prediction's scale error is scored)")
    fu.add_argument("--device", default="cpu", help="cpu, cuda, ... (default cpu)")
    fu.add_argument("--overwrite", action="store_true", help=checks.OVERWRITE_FOLDER_HELP)
    fu.set_defaults(func=run, check=check)


def check(a):
    checks.path("--data", a.data)
    checks.path("--out", a.out)
    checks.positive("--voxel-mm", a.voxel_mm)
    checks.positive("--trunc-mm", a.trunc_mm)
    checks.check_device("--device", a.device)
    return outputs.claim_folder(a.out, a.overwrite, command="fuse", inputs=[a.data, a.reference])


def run(args) -> None:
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
