"""``endosim view SEQ|PRED|EVAL``: a sequence, a prediction or an evaluation as a rerun recording.

rerun-sdk (https://rerun.io, the SLAM community's usual viewer) is an optional extra,
``pip install 'endosim[view]'``; without it the command refuses in one line. What is logged
(docs/export.md, "Viewing in rerun"):

- a **sequence** (meta.json): under ``world/truth`` its camera path as a line, and for every
  ``every``-th frame the camera (camera-to-world, mm) with a pinhole of K, its frame and its
  depth (the viewer back-projects depth under a pinhole into 3D itself, so no point cloud is
  logged); ``world/mesh`` from mesh.ply when present;
- a **prediction** (a sequence whose meta.json names ``source.predicted_by``, as ``endosim
  predict`` writes it): the same under ``world/prediction``, put into the frame of the reference
  sequence it records (Sim(3) on camera centres for relative depth, SE(3) for mm; the depth
  scaled by the same factor), beside that reference under ``world/truth`` at the same source
  frames;
- an **evaluation** (metrics.json of ``endosim eval`` or ``vo``): what it stores, per sequence
  the predicted and true point clouds of its middle frame (camera frame, mm), the depth and
  trajectory figures, and metrics.md. It stores no per-frame depth or predicted trajectory.

The recording goes to an .rrd file (``out``) or to a viewer spawned for it (``spawn``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from endosim import EndosimError, ParameterError, format as fmt
from endosim.atomic import atomic_path
from endosim.outputs import refuse_unusable
from endosim.ply import PlyError, read_ply
from train.options import VIEW_INSTALL_HINT as INSTALL_HINT, VIEW_MAX_FRAMES as MAX_FRAMES
from train.results import METRICS_FILE, Evaluation, read_evaluation

__all__ = [
    "MAX_FRAMES", "load_rerun", "input_kind", "read_metrics", "default_every", "read_cloud", "alignment",
    "log_sequence", "log_mesh", "plan_sequence", "log_prediction_or_sequence", "log_evaluation", "check_out",
    "recorded_input", "view",
]

APPLICATION = "endosim view"
KINDS = ("sequence", "prediction", "evaluation")
TRUTH_COLOUR = (40, 180, 60)
PREDICTION_COLOUR = (230, 50, 40)


def load_rerun():
    """The rerun module, or one line saying how to install it."""
    try:
        import rerun
    except ImportError:
        raise EndosimError(f"endosim view needs rerun-sdk, which is not installed: {INSTALL_HINT}") from None
    return rerun


def input_kind(path: str | os.PathLike) -> str:
    """"sequence", "prediction" or "evaluation" (see the module docstring), or one line saying why none."""
    path = Path(path)
    if not path.is_dir():
        raise EndosimError(f"{path}: no such folder (view takes a sequence, prediction or evaluation folder)")
    if (path / fmt.META_FILE).is_file():
        source = fmt.read_sequence(path).meta.get("source")
        return "prediction" if isinstance(source, dict) and isinstance(source.get("predicted_by"), dict) else "sequence"
    if (path / METRICS_FILE).is_file():
        read_metrics(path)
        return "evaluation"
    raise EndosimError(f"{path}: holds neither {fmt.META_FILE} (a sequence or prediction) nor "
                       f"{METRICS_FILE} (an evaluation)")


def read_metrics(folder: Path) -> Evaluation:
    """An evaluation's metrics.json (train.results.read_evaluation: versioned, checked to hold
    its per-sequence results)."""
    return read_evaluation(folder / METRICS_FILE)


def default_every(frames: int) -> int:
    """Every how many frames to log so that at most MAX_FRAMES are."""
    return max(1, math.ceil(frames / MAX_FRAMES))


def read_cloud(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(points (N, 3) mm, colours (N, 3) uint8) of an evaluation's cloud_*.ply
    (train.eval_report.write_point_cloud: ASCII, x y z red green blue)."""
    data = path.read_bytes()
    head, sep, body = data.partition(b"end_header\n")
    props = [line.split()[-1] for line in head.decode(errors="replace").splitlines() if line.startswith("property")]
    if not sep or props != ["x", "y", "z", "red", "green", "blue"]:
        raise EndosimError(f"{path}: not an ASCII x y z red green blue point cloud as endosim eval writes it")
    table = np.loadtxt(body.decode().splitlines(), ndmin=2) if body.strip() else np.zeros((0, 6))
    return table[:, :3].astype(np.float32), table[:, 3:].astype(np.uint8)


# --------------------------------------------------------------------------------------------
# Sequences and predictions


def alignment(pred: fmt.Sequence, ref: fmt.Sequence, frames: list[int]) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) taking the prediction's camera centres onto the reference's at its source
    frames: Sim(3) for relative depth, SE(3) (s = 1) for mm; the closest-to-identity solution
    when the path is too short or straight to fix a rotation (train.metrics.umeyama)."""
    from train.metrics import umeyama
    a, b = pred.poses[:, :3, 3], ref.poses[frames, :3, 3]
    s, R, t = umeyama(a, b, with_scale=pred.depth_unit == fmt.DEPTH_UNIT_RELATIVE, degenerate="minimal")
    return float(s), R, t


def log_sequence(rec, rr, seq: fmt.Sequence, role: str, indices: list[int], frame_numbers: list[int],
                 colour: tuple[int, int, int], align: tuple[float, np.ndarray, np.ndarray] | None = None) -> None:
    """Log seq's frames `indices` under world/<role>, on the timeline "frame" at
    `frame_numbers` (and "time" in seconds); `align` (s, R, t) moves its poses (and scales its
    depth) into another world frame."""
    s, R, t = align if align is not None else (1.0, np.eye(3), np.zeros(3))
    poses = seq.poses.copy()
    poses[:, :3, :3] = R @ poses[:, :3, :3]
    poses[:, :3, 3] = s * poses[:, :3, 3] @ R.T + t
    base = f"world/{role}"
    if seq.has_poses:
        rec.log(f"{base}/trajectory", rr.LineStrips3D([poses[:, :3, 3]], colors=[colour]), static=True)
    pinhole = seq.lens.is_pinhole and seq.depth_kind == fmt.DEPTH_KIND_Z
    if pinhole:         # a wide-angle lens has no pinhole: its images stay 2D
        rec.log(f"{base}/camera/image", rr.Pinhole(image_from_camera=seq.K, resolution=[seq.width, seq.height],
                                                      camera_xyz=rr.ViewCoordinates.RDF), static=True)
    for i, n in zip(indices, frame_numbers):
        rec.set_time("frame", sequence=int(n))
        rec.set_time("time", duration=float(seq.timestamps[i]))
        if seq.has_poses:
            rec.log(f"{base}/camera", rr.Transform3D(translation=poses[i, :3, 3], mat3x3=poses[i, :3, :3]))
        rec.log(f"{base}/camera/image/rgb", rr.EncodedImage(path=fmt.rgb_path(seq.path, i)))
        if seq.has_depth:     # depth in mm times s: 1000 / s stored units per metre
            rec.log(f"{base}/camera/image/depth", rr.DepthImage(seq.depth(i), meter=1000.0 / s))


def log_mesh(rec, rr, seq: fmt.Sequence) -> bool:
    """world/mesh from seq's mesh.ply when it has one (triangles only)."""
    if not seq.has_mesh:
        return False
    try:
        vertices, faces = read_ply(seq.mesh_path)
    except PlyError as e:
        raise EndosimError(f"{seq.mesh_path}: {e}") from None
    if faces.shape[1] != 3:
        raise EndosimError(f"{seq.mesh_path}: faces have {faces.shape[1]} corners; view logs triangles")
    rec.log("world/mesh", rr.Mesh3D(vertex_positions=vertices.astype(np.float32), triangle_indices=faces),
            static=True)
    return True


def plan_sequence(path: Path, kind: str, every: int | None) -> dict:
    """Everything view reads of a sequence or prediction, checked before anything is logged."""
    seq = fmt.read_sequence(path)
    every = default_every(len(seq)) if every is None else every
    plan = {"seq": seq, "every": every, "indices": list(range(0, len(seq), every)), "ref": None}
    if kind == "prediction":
        by = seq.meta["source"]["predicted_by"]
        kept = by.get("source_frames", list(range(len(seq))))
        if not isinstance(kept, list) or len(kept) != len(seq):
            raise EndosimError(f"{path / fmt.META_FILE}: source.predicted_by.source_frames does not list one "
                               f"source frame per frame ({len(seq)})")
        plan["source_frames"] = [int(k) for k in kept]
        if by.get("reference"):
            ref_path = Path(by["reference"])
            if not (ref_path / fmt.META_FILE).is_file():
                raise EndosimError(f"{path / fmt.META_FILE}: its reference {ref_path} is not a sequence folder "
                                   "(moved or deleted?)")
            ref = fmt.read_sequence(ref_path)
            if max(kept) >= len(ref):
                raise EndosimError(f"{path}: source frame {max(kept)} is beyond {ref_path}'s {len(ref)} frames")
            plan["ref"] = ref
    return plan


def log_prediction_or_sequence(rec, rr, plan: dict, mesh: bool) -> dict:
    seq, indices, ref = plan["seq"], plan["indices"], plan["ref"]
    summary = {"frames": len(indices), "every": plan["every"]}
    if "source_frames" not in plan:                    # a sequence: the measurement itself
        log_sequence(rec, rr, seq, "truth", indices, indices, TRUTH_COLOUR)
        summary["mesh"] = mesh and log_mesh(rec, rr, seq)
        return summary
    numbers = [plan["source_frames"][i] for i in indices]
    align = None
    if ref is not None and ref.has_poses and seq.has_poses:
        align = alignment(seq, ref, plan["source_frames"])
        summary["alignment_scale"] = align[0]
    log_sequence(rec, rr, seq, "prediction", indices, numbers, PREDICTION_COLOUR, align)
    if ref is not None:
        log_sequence(rec, rr, ref, "truth", numbers, numbers, TRUTH_COLOUR)
        summary["reference"] = str(ref.path)
        summary["mesh"] = mesh and log_mesh(rec, rr, ref)
    return summary


# --------------------------------------------------------------------------------------------
# Evaluations


def log_evaluation(rec, rr, folder: Path) -> dict:
    """An evaluation folder's figures, point clouds and tables (what train.evaluate writes)."""
    metrics = read_metrics(folder)
    if (folder / "metrics.md").is_file():
        rec.log("evaluation/metrics", rr.TextDocument((folder / "metrics.md").read_text(encoding="utf-8"),
                                                        media_type=rr.MediaType.MARKDOWN), static=True)
    clouds = 0
    for name in metrics.sequences:
        base = f"evaluation/{name}"
        for figure in ("depth", "trajectory"):
            png = folder / f"{figure}_{name}.png"
            if png.is_file():
                rec.log(f"{base}/{figure}_figure", rr.EncodedImage(path=png), static=True)
        rec.log(f"{base}/cloud", rr.ViewCoordinates.RDF, static=True)   # the camera frame: OpenCV axes
        for role, tag, colour in (("prediction", "pred", PREDICTION_COLOUR), ("truth", "ref", TRUTH_COLOUR)):
            ply = folder / f"cloud_{name}_{tag}.ply"
            if ply.is_file():
                points, colours = read_cloud(ply)
                rec.log(f"{base}/cloud/{role}", rr.Points3D(points, colors=colours), static=True)
                clouds += 1
    return {"sequences": list(metrics.sequences), "clouds": clouds}


# --------------------------------------------------------------------------------------------
# The recording


def check_out(out: Path, source: Path, overwrite: bool) -> None:
    """Refuse an --out that is not an .rrd file this command may write: inside the input, a
    folder, or an existing file that is not view's recording of the same input (without overwrite)."""
    if out.suffix != ".rrd":
        raise ParameterError("out", f"must name an .rrd file, got {out}")
    refuse_unusable(out, [source], "--out")
    if out.is_dir():
        raise EndosimError(f"{out}: is a folder; --out names the .rrd file to write")
    if out.exists() and not overwrite and recorded_input(out) != str(source.resolve()):
        raise EndosimError(f"{out}: exists and is not `endosim view`'s recording of {source}; "
                           "pass --overwrite to replace it, or choose another --out")


def recorded_input(rrd: Path) -> str | None:
    """The input an .rrd written by this command shows (its recording id), else None."""
    try:
        from rerun.chunk import RrdReader
        found = RrdReader(rrd).recordings()
    except Exception:      # not an .rrd, or not readable: it is not ours
        return None
    ours = [r.recording_id for r in found if r.application_id == APPLICATION]
    return ours[0] if len(found) == 1 and ours else None


def view(path: str | os.PathLike, out: str | os.PathLike | None = None, spawn: bool = False,
         every: int | None = None, mesh: bool = True, overwrite: bool = False) -> dict:
    """Log the folder ``path`` (a sequence, prediction or evaluation) to the .rrd file ``out``
    or a spawned viewer; every: log every N-th frame (default: at most MAX_FRAMES frames).
    Returns a summary: kind, frames logged, what else was logged."""
    rr = load_rerun()
    path = Path(path)
    if (out is None) == (not spawn):
        raise ParameterError("out", "or spawn: give exactly one (an .rrd file to write, or a viewer to open)")
    if every is not None and every < 1:
        raise ParameterError("every", f"must be at least 1, got {every}")
    kind = input_kind(path)
    if out is not None:
        out = Path(out)
        check_out(out, path, overwrite)
    plan = plan_sequence(path, kind, every) if kind != "evaluation" else None

    # the recording id is the input, so a later run knows its own file (check_out)
    rec = rr.RecordingStream(APPLICATION, recording_id=str(path.resolve()))

    def log_all() -> dict:
        summary = log_evaluation(rec, rr, path) if plan is None else log_prediction_or_sequence(rec, rr, plan, mesh)
        rec.flush()
        return summary

    if out is None:
        rec.spawn()
        summary = log_all()
    else:
        with atomic_path(out) as tmp:
            rec.save(tmp)
            summary = log_all()
            rec.disconnect()       # closes the file (and writes its footer) before it is renamed
    return {"kind": kind, "out": None if out is None else str(out), **summary}


# --------------------------------------------------------------------------------------------
# The subcommand
