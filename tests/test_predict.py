"""endosim predict: a checkpoint run on a sequence, a video or an image folder, written as a sequence."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from PIL import Image

from cli import main
from endosim import EndosimError, format as fmt
from endosim.validate import validate
from train.evaluate import predict_trajectory
from train.inference import load_checkpoint, predict_depths
from train.predict import crop_for, predict


@pytest.fixture(scope="module")
def ckpts(tiny_seq, smoke_checkpoint):
    """Smoke checkpoints: generalized at stride 1 and 2 (red input), self at stride 1."""
    return {"gen": smoke_checkpoint("generalized", tiny_seq),
            "gen2": smoke_checkpoint("generalized", tiny_seq, stride=2),
            "self": smoke_checkpoint("self", tiny_seq)}


def test_sequence_input_gives_evaluations_depth_and_trajectory(ckpts, tiny_seq, tmp_path):
    report = predict(ckpts["gen"], tiny_seq, tmp_path / "p", progress=False)
    assert report.frames == report.read == 10 and report.depth_unit == "mm"
    validate(tmp_path / "p")                          # deep: every frame readable
    out = fmt.read_sequence(tmp_path / "p")
    model, cfg, scale = load_checkpoint(ckpts["gen"])
    pred, _ = predict_depths(model, cfg, scale, tiny_seq)
    got = np.stack([out.depth(i) for i in range(len(out))])
    np.testing.assert_allclose(got, pred, rtol=1e-5, atol=1e-4)
    src = fmt.read_sequence(tiny_seq)
    np.testing.assert_array_equal(out.rgb(3), src.rgb(3))  # same size: the frames as given
    np.testing.assert_allclose(out.K, src.K)
    np.testing.assert_allclose(out.poses, predict_trajectory(model, cfg, scale, tiny_seq), atol=1e-6)
    np.testing.assert_allclose(out.timestamps, src.timestamps)
    by = out.meta["source"]["predicted_by"]
    assert by["method"] == "generalized" and by["config"]["stride"] == 1
    assert by["checkpoint"].endswith("last.pt") and by["reference"] == str(tiny_seq.resolve())
    assert by["source_frames"] == list(range(10)) and "chained" in by["poses"]
    assert out.depth_unit == "mm" and (tmp_path / "p" / "preview.png").stat().st_size > 1000


def test_stride_two_chains_nodes_and_interpolates_between(ckpts, tiny_seq, tmp_path):
    predict(ckpts["gen2"], tiny_seq, tmp_path / "p", progress=False)
    out = fmt.read_sequence(tmp_path / "p")
    model, cfg, scale = load_checkpoint(ckpts["gen2"])
    nodes = predict_trajectory(model, cfg, scale, tiny_seq, stride=2)          # frames 0, 2, .., 8
    assert len(out) == 10
    np.testing.assert_allclose(out.poses[::2], nodes, atol=1e-6)
    centres = out.poses[:, :3, 3]
    np.testing.assert_allclose(centres[3], (centres[2] + centres[4]) / 2, atol=1e-9)
    assert "slerp" in out.meta["source"]["predicted_by"]["poses"]
    # frame 9 comes after the last node: the network's motion over (7, 9) from frame 7's pose
    assert np.isfinite(out.poses[9]).all() and not np.allclose(out.poses[9], out.poses[8])


def test_every_keeps_every_nth_frame(ckpts, tiny_seq, tmp_path):
    predict(ckpts["gen"], tiny_seq, tmp_path / "p", every=3, progress=False)
    out = fmt.read_sequence(tmp_path / "p")
    model, cfg, scale = load_checkpoint(ckpts["gen"])
    pred, _ = predict_depths(model, cfg, scale, tiny_seq)
    assert out.meta["source"]["predicted_by"]["source_frames"] == [0, 3, 6, 9]
    np.testing.assert_allclose(np.stack([out.depth(i) for i in range(4)]), pred[[0, 3, 6, 9]],
                               rtol=1e-5, atol=1e-4)
    full = predict_trajectory(model, cfg, scale, tiny_seq)
    np.testing.assert_allclose(out.poses, full[[0, 3, 6, 9]], atol=1e-6)


def test_self_supervised_depth_is_relative_and_other_commands_read_it(ckpts, tiny_seq, tmp_path, capsys):
    out = tmp_path / "p"
    assert main(["predict", "--ckpt", str(ckpts["self"]), "--input", str(tiny_seq), "--out", str(out),
                 "--quiet"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert "10 frames of 10 read" in last and "frames/s" in last and "relative" in last
    assert fmt.read_sequence(out).depth_unit == "relative"
    assert main(["info", str(out)]) == 0
    assert "10 frames 64x64" in capsys.readouterr().out
    assert main(["preview", str(out), "-o", str(tmp_path / "sheet.png")]) == 0
    assert Image.open(tmp_path / "sheet.png").size[0] == 128
    assert main(["export-colmap", str(out), "--out", str(tmp_path / "colmap")]) == 0
    assert len((tmp_path / "colmap" / "images.txt").read_text().split("\n")) > 10


def _write_video(path, frames, fps=10):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, frames[0].shape[1::-1])
    for f in frames:
        writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    writer.release()


def test_video_input_with_K(ckpts, tiny_seq, tmp_path):
    src = fmt.read_sequence(tiny_seq)
    _write_video(tmp_path / "clip.avi", [src.rgb(i) for i in range(len(src))])
    K = src.K
    report = predict(ckpts["gen"], tmp_path / "clip.avi", tmp_path / "p",
                     K=(K[0, 0], K[1, 1], K[0, 2], K[1, 2]), progress=False)
    out = fmt.read_sequence(tmp_path / "p")
    assert report.frames == 10 and len(out) == 10
    np.testing.assert_allclose(out.K, K)
    np.testing.assert_allclose(out.timestamps, np.arange(10) / 10.0)
    assert np.abs(out.rgb(5).astype(int) - src.rgb(5)).mean() < 10   # MJPG is lossy
    assert out.meta["source"]["predicted_by"]["input_kind"] == "video"
    assert "reference" not in out.meta["source"]["predicted_by"]


def test_image_folder_is_centre_cropped_and_resized_keeping_pixel_centres(ckpts, tiny_seq, tmp_path):
    src = fmt.read_sequence(tiny_seq)
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(6):     # 128 x 96: crop to 128 x 128's aspect is impossible; crop columns to 96 x 96
        wide = np.concatenate([np.zeros((64, 16, 3), np.uint8), src.rgb(i), np.zeros((64, 16, 3), np.uint8)], 1)
        big = cv2.resize(wide, (192, 128), interpolation=cv2.INTER_LINEAR)
        Image.fromarray(big).save(folder / f"img_{i}.png")
    assert crop_for((192, 128), (64, 64)) == (32, 0, 128, 128)
    predict(ckpts["gen"], folder, tmp_path / "p", K=(100.0, 100.0, 95.5, 63.5), size=(64, 64),
            progress=False)
    out = fmt.read_sequence(tmp_path / "p")
    assert (out.width, out.height) == (64, 64) and len(out) == 6
    # crop shifts cx by 32 (95.5 -> 63.5); the 2x downscale maps u -> (u + 0.5) / 2 - 0.5
    np.testing.assert_allclose(out.K, [[50, 0, 31.5], [0, 50, 31.5], [0, 0, 1]])
    assert out.meta["source"]["predicted_by"]["crop"] == [32, 0, 128, 128]
    assert out.meta["source"]["predicted_by"]["input_kind"] == "images"


def test_intrinsics_from_cameras_txt_and_meta_json(ckpts, tiny_seq, tmp_path):
    src = fmt.read_sequence(tiny_seq)
    _write_video(tmp_path / "clip.avi", [src.rgb(i) for i in range(4)])
    main(["export-colmap", str(tiny_seq), "--out", str(tmp_path / "colmap")])
    for name, path in (("a", tmp_path / "colmap" / "cameras.txt"), ("b", tiny_seq / "meta.json")):
        predict(ckpts["gen"], tmp_path / "clip.avi", tmp_path / name, intrinsics=path, progress=False)
        np.testing.assert_allclose(fmt.read_sequence(tmp_path / name).K, src.K, atol=1e-9)


def _gray_folder(root, tiny_seq, size=(64, 64)):
    src = fmt.read_sequence(tiny_seq)
    root.mkdir()
    for i in range(4):
        Image.fromarray(src.rgb(i)).convert("L").resize(size).save(root / f"{i}.png")
    return root


def _colour_folder(root, tiny_seq, size):
    src = fmt.read_sequence(tiny_seq)
    root.mkdir()
    for i in range(4):
        Image.fromarray(src.rgb(i)).resize(size).save(root / f"{i}.png")
    return root


K_ARGS = ["--K", "60,60,31.5,31.5"]


def _opencv_camera(root, tiny_seq):
    """A 64x64 image folder and, beside it, a COLMAP camera with OPENCV distortion."""
    folder = _colour_folder(root / "c", tiny_seq, (64, 64))
    (root / "opencv.txt").write_text("1 OPENCV 64 64 60 60 32 32 -0.1 0.01 0 0\n")
    return folder
BAD_INPUTS = [
    # (name, make the input (tmp_path, tiny_seq) -> path, extra args, message part)
    ("unreadable video", lambda t, s: (t / "bad.mp4").write_bytes(b"not a video" * 50) and t / "bad.mp4",
     K_ARGS, "unreadable video"),
    ("missing file", lambda t, s: t / "nothing.mp4", K_ARGS, "does not exist"),
    ("video without K", lambda t, s: _write_video(t / "v.avi", [fmt.read_sequence(s).rgb(0)] * 3) or t / "v.avi",
     [], "no intrinsics"),
    ("images without K", lambda t, s: _colour_folder(t / "c", s, (64, 64)), [], "no intrinsics"),
    ("gray images, red checkpoint", lambda t, s: _gray_folder(t / "g", s), K_ARGS, "grayscale"),
    ("empty folder", lambda t, s: (t / "empty").mkdir() or t / "empty", K_ARGS, "no .png or .jpg"),
    ("size not divisible by 32", lambda t, s: _colour_folder(t / "c", s, (80, 56)),
     ["--K", "60,60,39.5,27.5"], "frames are 80x56, not a size the networks take (divisible by 32, at least 64x64)"),
    ("frames 64x32: divisible by 32, too small", lambda t, s: _colour_folder(t / "c", s, (64, 32)),
     ["--K", "60,60,31.5,15.5"], "frames are 64x32, not a size the networks take"),
    ("--size not divisible by 32", lambda t, s: _colour_folder(t / "c", s, (64, 64)),
     K_ARGS + ["--size", "70x64"], "--size 70x64: the networks take sizes divisible by 32 and at least 64x64"),
    ("sequence with --K", lambda t, s: s, K_ARGS, "brings its own K"),
    ("intrinsics for another size", lambda t, s: _colour_folder(t / "c", s, (96, 64)),
     ["--intrinsics", "META"], "intrinsics are for 64x64"),
    ("principal point outside", lambda t, s: _colour_folder(t / "c", s, (64, 64)),
     ["--K", "60,60,99,31.5"], "outside"),
    ("OPENCV distortion", _opencv_camera, ["--intrinsics", "OPENCV"], "OPENCV has lens distortion"),
]


@pytest.mark.parametrize("name,make,extra,message", BAD_INPUTS, ids=[b[0] for b in BAD_INPUTS])
def test_bad_inputs_are_one_line_errors_and_write_nothing(ckpts, tiny_seq, tmp_path, capsys,
                                                          name, make, extra, message):
    src = make(tmp_path, tiny_seq)
    files = {"META": tiny_seq / "meta.json", "OPENCV": tmp_path / "opencv.txt"}
    extra = [str(files.get(a, a)) for a in extra]
    out = tmp_path / "out"
    code = main(["predict", "--ckpt", str(ckpts["gen"]), "--input", str(src), "--out", str(out),
                 "--quiet", *extra])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1 and message in err, err
    assert not out.exists()


def test_missing_checkpoint_is_refused(tiny_seq, tmp_path):
    with pytest.raises(EndosimError, match="checkpoint not found"):
        predict(tmp_path / "none.pt", tiny_seq, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_finished_output_is_not_overwritten_without_flag(ckpts, tiny_seq, tmp_path):
    predict(ckpts["gen"], tiny_seq, tmp_path / "p", every=5, progress=False)
    with pytest.raises(EndosimError, match="--overwrite"):
        predict(ckpts["gen"], tiny_seq, tmp_path / "p", progress=False)
    predict(ckpts["gen"], tiny_seq, tmp_path / "p", overwrite=True, progress=False)
    assert json.loads((tmp_path / "p" / "meta.json").read_text())["frames"] == 10


def test_interpolated_rotation_is_on_the_geodesic():
    import torch

    from train.geometry import axis_angle_to_matrix
    from train.predict import interpolate_poses
    R = axis_angle_to_matrix(torch.tensor([[0.0, 0.0, 0.6]], dtype=torch.float64))[0].numpy()
    Pb = np.eye(4)
    Pb[:3, :3], Pb[:3, 3] = R, [4.0, 0.0, 0.0]
    got = interpolate_poses({0: np.eye(4), 4: Pb}, [0, 1, 4])
    half = axis_angle_to_matrix(torch.tensor([[0.0, 0.0, 0.15]], dtype=torch.float64))[0].numpy()
    np.testing.assert_allclose(got[1][:3, :3], half, atol=1e-9)
    np.testing.assert_allclose(got[1][:3, 3], [1.0, 0, 0])
    np.testing.assert_array_equal(got[4], Pb)


@pytest.fixture(scope="module")
def fisheye_ckpt(tiny_fisheye, smoke_checkpoint):
    return smoke_checkpoint("generalized", tiny_fisheye)


def test_a_fisheye_checkpoint_predicts_range_through_its_lens(fisheye_ckpt, tiny_fisheye, tmp_path):
    """A wide-angle sequence keeps its camera model: the output is range along the lens's rays
    (what the network learnt), at the training size the resized camera (endosim.lens.resize_camera),
    and equals the depths evaluation predicts."""
    from endosim import lens as L
    src = fmt.read_sequence(tiny_fisheye)
    out = predict(fisheye_ckpt, tiny_fisheye, tmp_path / "p", progress=False).out
    seq = fmt.read_sequence(out)
    assert seq.meta["version"] == 2 and seq.depth_kind == "range" and seq.lens == src.lens
    np.testing.assert_allclose(seq.K, src.K, atol=1e-12)
    model, cfg, scale = load_checkpoint(fisheye_ckpt)
    pred, _ = predict_depths(model, cfg, scale, tiny_fisheye)
    np.testing.assert_allclose(np.stack([seq.depth(i) for i in range(len(seq))]), pred, rtol=1e-5)
    big = fmt.read_sequence(predict(fisheye_ckpt, tiny_fisheye, tmp_path / "b", size=(128, 96), progress=False).out)
    K2, lens2 = L.resize_camera(src.K.copy() - [[0, 0, 0], [0, 0, 8], [0, 0, 0]], src.lens, (64, 48), (128, 96))
    np.testing.assert_allclose(big.K, K2, atol=1e-12)            # cropped to 64 x 48 (cy - 8), then doubled
    assert big.lens == lens2 and big.depth_kind == "range"


def test_frames_with_a_fisheye_meta_json_keep_its_lens(fisheye_ckpt, tiny_fisheye, tmp_path):
    src = fmt.read_sequence(tiny_fisheye)
    _write_video(tmp_path / "clip.avi", [src.rgb(i) for i in range(4)])
    seq = fmt.read_sequence(predict(fisheye_ckpt, tmp_path / "clip.avi", tmp_path / "v",
                                    intrinsics=tiny_fisheye / "meta.json", progress=False).out)
    assert seq.lens == src.lens and seq.depth_kind == "range"


def test_a_checkpoint_meets_only_its_kind_of_camera(ckpts, fisheye_ckpt, tiny_seq, tiny_fisheye, tmp_path, capsys):
    for ckpt, src, trained in ((ckpts["gen"], tiny_fisheye, "PINHOLE"), (fisheye_ckpt, tiny_seq, "OPENCV_FISHEYE")):
        out = tmp_path / f"out_{trained}"
        code = main(["predict", "--ckpt", str(ckpt), "--input", str(src), "--out", str(out), "--quiet"])
        err = capsys.readouterr().err.strip()
        assert code == 1 and len(err.splitlines()) == 1 and f"trained on {trained} frames" in err, err
        assert not out.exists()
