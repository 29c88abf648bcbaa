"""`endosim view` (train/view.py): each input kind written to an .rrd and read back with rerun's
own reader (rerun.chunk.RrdReader), the values checked against the folders; the refusals come
before anything is written; without rerun-sdk the command says how to install it."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from cli import view as view_command
from endosim import EndosimError, format as fmt
from endosim.writer import write_sequence
from train import view

W, H, N = 32, 24, 12
K = [[20.0, 0, (W - 1) / 2], [0, 20.0, (H - 1) / 2], [0, 0, 1]]


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def write_seq(path: Path, poses: np.ndarray, depth_scale: float = 1.0, **extra) -> Path:
    n = len(poses)
    rng = np.random.default_rng(0)
    meta = fmt.make_meta(frames=n, width=W, height=H, K=K, fps=10.0, light={"mode": "unknown"},
                         source=extra.pop("source", {"generator": "test"}), **extra)
    depths = [np.full((H, W), (20.0 + i) * depth_scale, np.float32) for i in range(n)]
    return write_sequence(path, rgbs=[rng.integers(0, 255, (H, W, 3), dtype=np.uint8) for _ in range(n)],
                          depths=depths, timestamps=np.arange(n) / 10.0, poses=poses, meta=meta)


def truth_poses(n: int = N) -> np.ndarray:
    P = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):           # a curved path, so the alignment's rotation is determined
        P[i, :3, :3] = rot_z(0.05 * i)
        P[i, :3, 3] = [3.0 * i, 0.2 * i ** 2, 1.0 * i]
    return P


@pytest.fixture
def seq(tmp_path) -> Path:
    path = write_seq(tmp_path / "seq", truth_poses())
    verts = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]], np.float32)
    fmt.write_mesh(path, verts, np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3]], np.int32))
    return path


def run_view(*argv) -> None:
    parser = argparse.ArgumentParser()
    view_command.add(parser.add_subparsers())
    args = parser.parse_args(["view", *map(str, argv)])
    args.func(args)


def logged(rrd: Path) -> dict[str, dict[str, list]]:
    """entity path -> column name -> values, rows in logging order, read back by rerun."""
    from rerun.chunk import RrdReader
    out: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        cols = out.setdefault(chunk.entity_path, {})
        for name, column in zip(batch.schema.names, batch.columns):
            if name in ("log_time", "rerun.controls.RowId"):      # wall-clock stamps: not ours to check
                continue
            cols.setdefault(name, []).extend(column.to_pylist())
    return out


def frames_of(entity: dict) -> list[int]:
    return entity["frame"]


def test_a_sequence_is_written_and_reads_back(seq, tmp_path, capsys):
    rr = pytest.importorskip("rerun")
    rrd = tmp_path / "seq.rrd"
    run_view(seq, "--out", rrd)
    assert "sequence" in capsys.readouterr().out and rrd.is_file()
    got = logged(rrd)
    cam = got["/world/truth/camera"]
    assert frames_of(cam) == list(range(N))
    np.testing.assert_allclose([t[0] for t in cam["Transform3D:translation"]], truth_poses()[:, :3, 3], atol=1e-4)
    np.testing.assert_allclose(np.reshape(cam["Transform3D:mat3x3"][5], (3, 3)).T, rot_z(0.25), atol=1e-6)
    pinhole = got["/world/truth/camera/image"]
    np.testing.assert_allclose(np.reshape(pinhole["Pinhole:image_from_camera"][0], (3, 3)).T, K)
    assert pinhole["Pinhole:resolution"][0] == [[W, H]]
    assert pinhole["Pinhole:camera_xyz"][0] == rr.ViewCoordinates.RDF.as_arrow_array().to_pylist()  # OpenCV axes
    assert len(got["/world/truth/camera/image/rgb"]["EncodedImage:blob"]) == N
    depth = got["/world/truth/camera/image/depth"]
    assert len(depth["DepthImage:buffer"]) == N and depth["DepthImage:meter"][0] == [1000.0]
    assert np.frombuffer(bytes(depth["DepthImage:buffer"][3][0]), np.float32)[0] == 23.0   # frame 3, mm
    strip = got["/world/truth/trajectory"]["LineStrips3D:strips"][0][0]
    np.testing.assert_allclose(strip, truth_poses()[:, :3, 3], atol=1e-4)
    assert len(got["/world/mesh"]["Mesh3D:vertex_positions"][0]) == 4
    assert not any(e.startswith("/world/prediction") for e in got)


def test_every_decimates_and_long_sequences_are_decimated_by_default(seq, tmp_path):
    pytest.importorskip("rerun")
    run_view(seq, "--out", tmp_path / "a.rrd", "--every", 5, "--no-mesh")
    got = logged(tmp_path / "a.rrd")
    assert frames_of(got["/world/truth/camera/image/rgb"]) == [0, 5, 10]
    assert len(got["/world/truth/trajectory"]["LineStrips3D:strips"][0][0]) == N   # the path is whole
    assert "/world/mesh" not in got
    assert [view.default_every(n) for n in (1, view.MAX_FRAMES, view.MAX_FRAMES + 1, 500)] == [1, 1, 2, 5]


def test_a_prediction_is_aligned_beside_its_reference(seq, tmp_path):
    """A relative prediction of every 2nd frame, in its own frame at half scale: logged beside
    the reference at the same source frames, poses and depth carried back into millimetres."""
    pytest.importorskip("rerun")
    kept = list(range(0, N, 2))
    s, R, t = 0.5, rot_z(0.7), np.array([5.0, -2.0, 1.0])      # reference -> prediction
    pred_poses = truth_poses()[kept]
    pred_poses[:, :3, :3] = R @ pred_poses[:, :3, :3]
    pred_poses[:, :3, 3] = s * pred_poses[:, :3, 3] @ R.T + t
    by = {"reference": str(seq.resolve()), "source_frames": kept, "checkpoint": "x.pt"}
    pred = write_seq(tmp_path / "pred", pred_poses, depth_scale=s, depth_unit=fmt.DEPTH_UNIT_RELATIVE,
                     source={"predicted_by": by})
    assert view.input_kind(pred) == "prediction"
    run_view(pred, "--out", tmp_path / "p.rrd")
    got = logged(tmp_path / "p.rrd")
    p_cam, t_cam = got["/world/prediction/camera"], got["/world/truth/camera"]
    assert frames_of(p_cam) == frames_of(t_cam) == kept
    np.testing.assert_allclose([x[0] for x in p_cam["Transform3D:translation"]],
                               [x[0] for x in t_cam["Transform3D:translation"]], atol=1e-3)
    np.testing.assert_allclose(p_cam["Transform3D:mat3x3"], t_cam["Transform3D:mat3x3"], atol=1e-5)
    # predicted depth is half the truth's, so 500 stored units are one metre
    assert got["/world/prediction/camera/image/depth"]["DepthImage:meter"][0][0] == pytest.approx(500.0)
    assert got["/world/truth/camera/image/depth"]["DepthImage:meter"][0] == [1000.0]
    assert "/world/mesh" in got                                     # the reference's mesh


def test_a_prediction_whose_reference_is_gone_is_refused(seq, tmp_path):
    pytest.importorskip("rerun")
    by = {"reference": str(tmp_path / "moved"), "source_frames": list(range(N))}
    pred = write_seq(tmp_path / "pred", truth_poses(), source={"predicted_by": by})
    with pytest.raises(EndosimError, match=r"reference .*moved is not a sequence folder"):
        run_view(pred, "--out", tmp_path / "p.rrd")
    assert not (tmp_path / "p.rrd").exists()


def test_an_evaluation_logs_its_clouds_figures_and_tables(tmp_path):
    pytest.importorskip("rerun")
    from train.eval_report import write_point_cloud
    from train.results import Evaluation, write_evaluation
    ev = tmp_path / "eval"
    ev.mkdir()
    write_evaluation(Evaluation(checkpoint="x.pt", method="self", sequences={"subject_1": {}}), ev)
    (ev / "metrics.md").write_text("| method | abs_rel |\n|---|---|\n| self | 0.1 |\n")
    Image.new("RGB", (40, 20), (9, 9, 9)).save(ev / "depth_subject_1.png")
    depth = np.full((H, W), 30.0, np.float32)
    depth[0, :5] = 0                                                # no surface: no point
    rgb = np.full((H, W, 3), 0.5, np.float32)
    write_point_cloud(ev / "cloud_subject_1_pred.ply", depth, np.asarray(K), rgb)
    write_point_cloud(ev / "cloud_subject_1_ref.ply", depth * 1.1, np.asarray(K), rgb)
    assert view.input_kind(ev) == "evaluation"
    run_view(ev, "--out", tmp_path / "e.rrd")
    got = logged(tmp_path / "e.rrd")
    pred = got["/evaluation/subject_1/cloud/prediction"]["Points3D:positions"][0]
    ref = got["/evaluation/subject_1/cloud/truth"]["Points3D:positions"][0]
    assert len(pred) == len(ref) == H * W - 5
    assert pred[0][2] == pytest.approx(30.0) and ref[0][2] == pytest.approx(33.0)
    assert "/evaluation/subject_1/depth_figure" in got
    assert "/evaluation/subject_1/trajectory_figure" not in got     # absent file: nothing logged
    assert "abs_rel" in got["/evaluation/metrics"]["TextDocument:text"][0][0]


def test_an_unversioned_evaluation_is_refused_naming_its_file(tmp_path):
    """metrics.json is read through train.results: one written before results were versioned
    is refused in one line that names the file and the conversion."""
    ev = tmp_path / "eval"
    ev.mkdir()
    (ev / "metrics.json").write_text('{"method": "self", "sequences": {"subject_1": {}}}')
    with pytest.raises(EndosimError, match=r"eval/metrics.json: no results version .*upgrade-results"):
        view.input_kind(ev)


def test_refusals_come_before_any_file_is_written(seq, tmp_path):
    pytest.importorskip("rerun")
    (tmp_path / "empty").mkdir()
    (tmp_path / "other.rrd").write_bytes(b"not ours")
    cases = [((tmp_path / "nothing", "--out", tmp_path / "x.rrd"), "no such folder"),
             ((tmp_path / "empty", "--out", tmp_path / "x.rrd"), "holds neither meta.json"),
             ((seq, "--out", tmp_path / "x.txt"), "must name an .rrd file"),
             ((seq, "--out", seq / "x.rrd"), "is inside the input"),
             ((seq, "--out", tmp_path / "x.rrd", "--every", 0), "every must be at least 1"),
             ((seq, "--out", tmp_path / "other.rrd"), "exists and is not `endosim view`'s recording")]
    for argv, message in cases:
        with pytest.raises(EndosimError, match=message):
            run_view(*argv)
    assert not (tmp_path / "x.rrd").exists() and not (seq / "x.rrd").exists()
    assert (tmp_path / "other.rrd").read_bytes() == b"not ours"
    run_view(seq, "--out", tmp_path / "other.rrd", "--overwrite")
    assert "/world/truth/camera" in logged(tmp_path / "other.rrd")


def test_its_own_recording_of_the_same_input_is_replaced(seq, tmp_path):
    pytest.importorskip("rerun")
    rrd = tmp_path / "seq.rrd"
    run_view(seq, "--out", rrd, "--every", 4)
    run_view(seq, "--out", rrd, "--every", 6)                      # the same input: replaced
    assert frames_of(logged(rrd)["/world/truth/camera"]) == [0, 6]
    other = write_seq(tmp_path / "other", truth_poses(3))
    with pytest.raises(EndosimError, match="is not `endosim view`'s recording of"):
        run_view(other, "--out", rrd)


def test_spawn_opens_a_viewer_and_writes_no_file(seq, tmp_path, monkeypatch):
    rr = pytest.importorskip("rerun")
    spawned = []
    monkeypatch.setattr(rr.RecordingStream, "spawn", lambda self, **kw: spawned.append(self))
    run_view(seq, "--spawn")
    assert len(spawned) == 1 and not list(tmp_path.glob("*.rrd"))


def test_without_rerun_it_says_how_to_install_it(seq, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)                 # `import rerun` raises ImportError
    with pytest.raises(EndosimError, match=r"rerun-sdk, which is not installed: pip install 'endosim\[view\]'"):
        run_view(seq, "--out", tmp_path / "x.rrd")
    assert not (tmp_path / "x.rrd").exists()


def test_importing_the_module_loads_neither_rerun_nor_torch():
    code = "import sys, train.view; print(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.returncode == 0, out.stderr
    tops = {m.split(".")[0] for m in out.stdout.split()}
    assert not {"rerun", "torch", "sim", "real", "mitsuba"} & tops


def test_a_wide_angle_sequence_gets_no_pinhole(tmp_path):
    """Range depth through a fisheye is not a pinhole's z-depth: frames and depth stay 2D."""
    pytest.importorskip("rerun")
    from endosim import lens as lenses
    camera = lenses.camera_meta(lenses.Lens("OPENCV_FISHEYE", (0.0, 0.0, 0.0, 0.0)), np.asarray(K))
    fisheye = write_seq(tmp_path / "fisheye", truth_poses(4), camera=camera, depth_kind=fmt.DEPTH_KIND_RANGE)
    run_view(fisheye, "--out", tmp_path / "f.rrd")
    got = logged(tmp_path / "f.rrd")
    assert "/world/truth/camera/image" not in got
    assert len(got["/world/truth/camera/image/depth"]["DepthImage:buffer"]) == 4
    assert frames_of(got["/world/truth/camera"]) == [0, 1, 2, 3]
