"""Issue 14, case by case: every bad input is one line `endosim: error: ...` (or argparse's exit 2)
naming the value, given before any work, and leaves nothing behind. Each row: the command (run
in-process through cli.main), the exit code and the first words of the error line.
{tmp} in a command or an expected line is the test's folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import cli
from endosim import format as fmt
from endosim.lens import Lens
from endosim.writer import write_sequence

H, W = 12, 16


def write_seq(path: Path, depth_value: float = 50.0, rgb_value: int = 120, frames: int = 3, **meta_extra) -> Path:
    """A valid sequence of 3 (constant) frames unless told, written with the format's own writer."""
    n = frames
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = np.arange(n)
    meta = fmt.make_meta(frames=n, width=W, height=H, K=[[10, 0, 8], [0, 10, 6], [0, 0, 1]], fps=30.0,
                         light={}, source={}, **meta_extra)
    write_sequence(path, rgbs=[np.full((H, W, 3), rgb_value, np.uint8)] * n,
                   depths=[np.full((H, W), depth_value, np.float32)] * n,
                   timestamps=np.arange(n) / 30.0, poses=poses, meta=meta)
    return path


def scene(tmp: Path, text: str) -> str:
    path = tmp / "bad.toml"
    path.write_text(text)
    return str(path)


def render(tmp: Path, *extra: str) -> list[str]:
    return ["render", "--n", "2", "--out", str(tmp / "out"), "--quiet", *extra]


def train(tmp: Path, *extra: str) -> list[str]:
    return ["train", "--method", "self", "--data", str(tmp / "seq"), "--out", str(tmp / "run"),
            "--preset", "smoke", "--quiet", *extra]


def predict(tmp: Path, *extra: str) -> list[str]:
    return ["predict", "--ckpt", str(tmp / "x.pt"), "--input", str(tmp / "seq"), "--out", str(tmp / "pred"),
            "--quiet", *extra]


def setup_seq(tmp):
    write_seq(tmp / "seq")


def setup_garbage_mesh(tmp):
    write_seq(tmp / "seq")
    (tmp / "seq" / "mesh.ply").write_bytes(b"\x00garbage" * 50)


def setup_truncated_mesh(tmp):
    write_seq(tmp / "seq")
    fmt.write_mesh(tmp / "seq", np.zeros((4, 3)), np.array([[0, 1, 2], [1, 2, 3]]))
    data = (tmp / "seq" / "mesh.ply").read_bytes()
    (tmp / "seq" / "mesh.ply").write_bytes(data[:-5])


def setup_nonfinite_mesh(tmp):
    write_seq(tmp / "seq")
    fmt.write_mesh(tmp / "seq", np.array([[0, 0, 0], [1, 0, 0], [np.inf, 1, 0]]), np.array([[0, 1, 2]]))


def setup_out_file(name):
    def setup(tmp):
        write_seq(tmp / "seq")
        (tmp / "out").mkdir()
        (tmp / "out" / name).write_text("made by someone else\n")
    return setup


def setup_resume_ckpt(tmp):
    import torch

    from train.config import config_to_dict, make_config
    write_seq(tmp / "seq")
    (tmp / "run").mkdir()
    cfg = make_config("self", [str(tmp / "first")], "smoke")
    torch.save({"config": config_to_dict(cfg)}, tmp / "run" / "last.pt")


def setup_resume_same_data(tmp):
    import torch

    from train.config import config_to_dict, make_config
    write_seq(tmp / "seq")
    (tmp / "run").mkdir()
    cfg = make_config("self", [str(tmp / "seq")], "smoke")
    torch.save({"config": config_to_dict(cfg)}, tmp / "run" / "last.pt")


def setup_sheet(tmp):
    write_seq(tmp / "seq")
    (tmp / "sheet.png").write_bytes(b"an older sheet")


def setup_src(tmp):
    (tmp / "src").mkdir()


def setup_frames(tmp):
    from PIL import Image
    (tmp / "src").mkdir()
    for i in range(3):
        Image.fromarray(np.full((12, 16, 3), 60 * i, np.uint8)).save(tmp / "src" / f"{i:03d}.png")


def setup_bad_frame(kind):
    """A valid sequence whose last frame (frame 2: after a lit one) is damaged as the probe did."""
    def setup(tmp):
        from PIL import Image
        write_seq(tmp / "seq")
        frame = tmp / "seq" / "rgb" / "000002.png"
        if kind == "cut":
            data = frame.read_bytes()
            frame.write_bytes(data[:len(data) // 2])
        elif kind == "resized":
            Image.fromarray(np.full((24, 32, 3), 120, np.uint8)).save(frame)
        else:
            Image.fromarray(np.full((H, W), 120, np.uint8)).save(frame)   # greyscale, mode L
    return setup


def setup_no_poses(tmp):
    write_seq(tmp / "seq")
    meta = fmt.read_meta(tmp / "seq")
    (tmp / "seq" / fmt.POSES_FILE).unlink()
    fmt.write_meta(tmp / "seq", {**meta, "poses": fmt.NO_GROUND_TRUTH})


def lens_seq(tmp: Path, lens) -> Path:
    from endosim.lens import camera_meta
    K = np.array([[10, 0, 8], [0, 10, 6], [0, 0, 1]], float)
    return write_seq(tmp / "seq", camera=camera_meta(lens, K), depth_kind="range")


N1 = {"n": "1000000000000"}

# (id, setup or None, argv builder, exit code, first words of the error line)
CASES = [
    # -- part 1: tracebacks before
    ("scene not utf-8", None, lambda t: render(t, "--scene", scene_bytes(t)), 1, "{tmp}/bad.toml: not UTF-8"),
    ("size 100000x100000", None, lambda t: render(t, "--size", "100000x100000"), 1,
     "<command line>: the scene (camera 100000 x 100000"),
    ("camera keys 100000", None,
     lambda t: render(t, "--scene", scene(t, "[camera]\nwidth = 100000\nheight = 100000\n")),
     1, "{tmp}/bad.toml: the scene (camera 100000 x 100000"),
    ("texture 1e8", None,
     lambda t: render(t, "--scene", scene(t, "[texture]\nwidth = 100000000\nheight = 100000000\n")),
     1, "{tmp}/bad.toml: the scene (camera 288 x 256 at spp 3, mesh 600 x 240, "
        "texture 100000000 x 100000000) needs about"),
    ("rings 1e8", None,
     lambda t: render(t, "--scene", scene(t, "[anatomy]\nrings = 100000000\nsegments = 100000000\n")),
     1, "{tmp}/bad.toml: the scene (camera 288 x 256 at spp 3, mesh 100000000 x 100000000"),
    ("rings beyond int64", None, lambda t: render(t, "--scene", scene(t, "[anatomy]\nrings = 99999999999999999999\n")),
     1, "{tmp}/bad.toml: the scene (camera 288 x 256 at spp 3, mesh 99999999999999999999 x 240"),
    ("n 1e12", None, lambda t: ["render", "--n", "1000000000000", "--out", str(t / "out")], 1,
     "--n must be an integer in [1, 10000000], got 1000000000000"),
    ("n beyond int64", None, lambda t: ["render", "--n", str(2 ** 70), "--out", str(t / "out")], 1,
     "--n must be an integer in [1, 10000000]"),
    ("spp 1e11", None, lambda t: render(t, "--spp", "100000000000"), 1,
     "<command line>: the scene (camera 288 x 256 at spp 100000000000"),
    ("spp 0", None, lambda t: render(t, "--spp", "0"), 1, "--spp must be an integer in [1,"),
    ("seed -1", None, lambda t: render(t, "--seed", "-1"), 1,
     "--seed must be an integer in [0, 9223372036854775807], got -1"),
    ("exposure_percentile 150", None, lambda t: render(t, "--scene", scene(t, "[render]\nexposure_percentile = 150\n")),
     1, "{tmp}/bad.toml: render.exposure_percentile must be in (0, 100], got 150"),
    ("train lr nan", setup_seq, lambda t: train(t, "--lr", "nan"), 1, "--lr must be a finite number > 0, got nan"),
    ("train lr -1", setup_seq, lambda t: train(t, "--lr", "-1"), 1, "--lr must be a finite number > 0, got -1.0"),
    ("train lr -1e-3", setup_seq, lambda t: train(t, "--lr", "-1e-3"), 1, "--lr must be a finite number > 0"),
    ("train batch 0", setup_seq, lambda t: train(t, "--batch-size", "0"), 1, "--batch-size must be an integer in [1,"),
    ("train size too big for memory", setup_seq, lambda t: train(t, "--size", "65536x65536"), 1,
     "training at --size 65536x65536 with batch 1 needs about 16384.0 GiB of memory; this machine has"),
    ("train size 32x32", setup_seq, lambda t: train(t, "--size", "32x32"), 1,
     "image size 32x32 must be at least 64x64"),
    ("train device typo", setup_seq, lambda t: train(t, "--device", "gpu"), 1,
     "--device must be auto, cpu, cuda or cuda:N, got 'gpu'"),
    # -- part 3: silent wrong results before
    ("exposure_level -1", None, lambda t: render(t, "--scene", scene(t, "[render]\nexposure_level = -1\n")),
     1, "{tmp}/bad.toml: render.exposure_level must be > 0, got -1"),
    ("exposure_time_constant -0.5", None,
     lambda t: render(t, "--scene", scene(t, "[render]\nexposure_time_constant = -0.5\n")),
     1, "{tmp}/bad.toml: render.exposure_time_constant must be >= 0 seconds (0: no smoothing), got -0.5"),
    ("mucosa_rgb out of [0, 1]", None,
     lambda t: render(t, "--scene", scene(t, "[texture]\nmucosa_rgb = [2.0, -1.0, 0.5]\n")),
     1, "{tmp}/bad.toml: texture.mucosa_rgb values must be in (0, 1]"),
    ("specular -1", None, lambda t: render(t, "--scene", scene(t, "[render]\nspecular = -1\n")), 1,
     "{tmp}/bad.toml: render.specular must be >= 0, got -1"),
    ("train epochs 0", setup_seq, lambda t: train(t, "--epochs", "0"), 1, "--epochs must be an integer in [1,"),
    ("train resume other data", setup_resume_ckpt, lambda t: train(t, "--resume"), 1,
     "{tmp}/run/last.pt: was trained on --data {tmp}/first, not {tmp}/seq"),
    ("info garbage mesh", setup_garbage_mesh, lambda t: ["info", str(t / "seq")], 1,
     "{tmp}/seq/mesh.ply: not a readable mesh (not a PLY file"),
    ("info truncated mesh", setup_truncated_mesh, lambda t: ["info", str(t / "seq")], 1,
     "{tmp}/seq/mesh.ply: not a readable mesh (truncated"),
    ("info non-finite mesh", setup_nonfinite_mesh, lambda t: ["info", str(t / "seq")], 1,
     "{tmp}/seq/mesh.ply: not a readable mesh (non-finite vertex coordinates)"),
    ("info depth 1e30", lambda t: write_seq(t / "seq", depth_value=1e30), lambda t: ["info", str(t / "seq")], 1,
     "{tmp}/seq/depth/000000.npy: depth 1e+30 to 1e+30 mm is outside the plausible range for mm"),
    ("info depth outside declared range", lambda t: write_seq(t / "seq", depth_value=500.0, depth_range_mm=[0, 300]),
     lambda t: ["info", str(t / "seq")], 1,
     "{tmp}/seq/depth/000000.npy: depth 500 to 500 mm is outside meta.json depth_range_mm [0, 300]"),
    ("info bad declared range", lambda t: write_seq(t / "seq", depth_range_mm=[5, 1]),
     lambda t: ["info", str(t / "seq")], 1, "{tmp}/seq/meta.json: depth_range_mm must be [lo, hi] mm"),
    ("info all-black frames", lambda t: write_seq(t / "seq", rgb_value=0), lambda t: ["info", str(t / "seq")], 1,
     "{tmp}/seq/rgb: every frame is black"),
    # -- part 4: outputs overwritten before
    ("export-colmap existing", setup_out_file("cameras.txt"),
     lambda t: ["export-colmap", str(t / "seq"), "--out", str(t / "out")], 1,
     "{tmp}/out: folder is not empty (holds cameras.txt); pass --overwrite"),
    ("eval existing metrics", setup_out_file("metrics.json"),
     lambda t: ["eval", "--ckpt", str(t / "x.pt"), "--data", str(t / "seq"), "--out", str(t / "out")], 1,
     "{tmp}/out: folder is not empty (holds metrics.json); pass --overwrite"),
    ("vo existing metrics", setup_out_file("metrics.json"),
     lambda t: ["vo", "--data", str(t / "seq"), "--out", str(t / "out")], 1, "{tmp}/out: folder is not empty"),
    ("fuse existing mesh", setup_out_file("mesh.ply"),
     lambda t: ["fuse", "--data", str(t / "seq"), "--out", str(t / "out")], 1, "{tmp}/out: folder is not empty"),
    ("preview existing sheet", setup_sheet, lambda t: ["preview", str(t / "seq"), "-o", str(t / "sheet.png")], 1,
     "{tmp}/sheet.png: exists; pass --overwrite"),
    # -- part 5: smaller
    ("light intensity inf", None, lambda t: render(t, "--scene", scene(t, "[light]\nintensity = inf\n")), 1,
     "{tmp}/bad.toml: light.intensity must be finite, got inf"),
    ("lens folds over: names the scene", None, lambda t: render(t, "--size", "96x80", "--scene", scene(
        t, "[camera]\nfov_deg = 115.0\n[randomize]\nlens_k1 = [-0.2, -0.2]\n")), 1, "{tmp}/bad.toml: lens {{"),
    ("preview -o a folder", setup_seq, lambda t: ["preview", str(t / "seq"), "-o", str(t)], 1,
     "{tmp}: is a folder; -o names the file to write"),
    ("preview -o jpg", setup_seq, lambda t: ["preview", str(t / "seq"), "-o", str(t / "s.jpg")], 1,
     "-o {tmp}/s.jpg: the contact sheet is a PNG"),
    ("size -64x48", None, lambda t: render(t, "--size", "-64x48"), 2,
     "endosim render: error: argument --size: size must be at least 8x8, got '-64x48'"),
    ("out empty", None, lambda t: ["render", "--n", "2", "--out", ""], 1, "--out must not be empty"),
    ("import out inside source", setup_src,
     lambda t: ["import", "frames", str(t / "src"), "--K", "10,10,8,6", "--out", str(t / "src" / "seq")], 1,
     "--out {tmp}/src/seq is inside the input {tmp}/src"),
    ("import --size upscales", setup_frames,
     lambda t: ["import", "frames", str(t / "src"), "--K", "10,10,7.5,5.5", "--size", "32x24", "--out",
                str(t / "seq")], 1,
     "{tmp}/src/000.png: --size 32x24 is larger than the source frames (16x12); import only downscales"),
    # -- issue 27, the probe's findings
    ("fps 1e308", None, lambda t: render(t, "--scene", scene(t, "[trajectory]\nfps = 1e308\n")), 1,
     "{tmp}/bad.toml: trajectory.fps must be in [0.1, 10000], got 1e+308"),
    ("centreline 1e300", None, lambda t: render(t, "--scene", scene(t, "[anatomy]\ncentreline_mm = 1e300\n")), 1,
     "{tmp}/bad.toml: anatomy.centreline_mm must be in [50, 5000] mm, got 1e+300"),
    ("centreline 1e-9: its own error", None,
     lambda t: render(t, "--scene", scene(t, "[anatomy]\ncentreline_mm = 1e-9\n")), 1,
     "{tmp}/bad.toml: anatomy.centreline_mm must be in [50, 5000] mm, got 1e-09"),
    ("radius_profile unsorted: its own error", None, lambda t: render(t, "--scene", scene(
        t, "[anatomy]\nradius_profile = [[0.5, 40.0], [0.0, 42.0], [1.0, 9.0]]\n")), 1,
     "{tmp}/bad.toml: anatomy.radius_profile fractions must increase strictly within [0, 1], got [0.5, 0.0, 1.0]"),
    ("noise 1e300", None, lambda t: render(t, "--scene", scene(t, "[anatomy]\nnoise_mm = 1e300\n")), 1,
     "{tmp}/bad.toml: anatomy.noise_mm must be <= 5000 mm"),
    ("speed 1e300", None, lambda t: render(t, "--scene", scene(t, "[trajectory]\nspeed_mm_s = [1e300, 1e301]\n")), 1,
     "{tmp}/bad.toml: trajectory.speed_mm_s must be [lo, hi] with 0 < lo <= hi <= 10000"),
    ("fisheye k1 1e9", None, lambda t: render(t, "--scene", scene(
        t, '[camera]\nmodel = "opencv_fisheye"\nfov_deg = 160\nlens_params = [1e9, 0, 0, 0]\n')), 1,
     "{tmp}/bad.toml: camera.lens_params [1000000000.0, 0, 0, 0] (opencv_fisheye, fov_deg 160) put the field's "
     "edge 1.95e+09 times further out"),
    ("fisheye beyond its fold: names the scene", None, lambda t: render(t, "--scene", scene(
        t, '[camera]\nmodel = "opencv_fisheye"\nfov_deg = 170\nlens_params = [-0.2, 0, 0, 0]\n')), 1,
     "{tmp}/bad.toml: camera.lens_params [-0.2, 0, 0, 0] (opencv_fisheye): the ray at fov_deg / 2 = 85 degrees "
     "is beyond the lens's fold (73.97 degrees)"),
    ("info rgb cut in half", setup_bad_frame("cut"), lambda t: ["info", str(t / "seq")], 1,
     "{tmp}/seq/rgb/000002.png: truncated or not a PNG"),
    ("info frame resized", setup_bad_frame("resized"), lambda t: ["info", str(t / "seq")], 1,
     "{tmp}/seq/rgb/000002.png: expected shape (12, 16, 3), got (24, 32, 3)"),
    ("info greyscale frame", setup_bad_frame("grey"), lambda t: ["info", str(t / "seq")], 1,
     "{tmp}/seq/rgb/000002.png: expected an 8-bit RGB PNG, got mode 'L'"),
    ("info all-zero depth", lambda t: write_seq(t / "seq", depth_value=0.0), lambda t: ["info", str(t / "seq")], 1,
     "{tmp}/seq/depth: every depth map is 0"),
    ("train weight alpha -5", setup_seq, lambda t: train(t, "--weight", "alpha=-5"), 1,
     "--weight alpha=-5: alpha must be a finite number in [0, 1]"),
    ("train weight alpha nan", setup_seq, lambda t: train(t, "--weight", "alpha=nan"), 1,
     "--weight alpha=nan: alpha must be a finite number in [0, 1]"),
    ("train weight gamma inf", setup_seq, lambda t: train(t, "--weight", "gamma=inf"), 1,
     "--weight gamma=inf: gamma must be a finite number in [0, 1e+06], got inf"),
    ("train weight theta -1", setup_seq, lambda t: train(t, "--weight", "theta=-1"), 1,
     "--weight theta=-1: theta must be a finite number in [0, 1e+06]"),
    ("train resume --lr", setup_resume_same_data, lambda t: train(t, "--resume", "--lr", "0.5"), 1,
     "{tmp}/run/last.pt: --lr 0.5 differs from the run's 0.0001; --resume continues the run as it was started"),
    ("train resume --size", setup_resume_same_data, lambda t: train(t, "--resume", "--size", "96x64"), 1,
     "{tmp}/run/last.pt: --size 96x64 differs from the run's 64x64"),
    ("vo 1 frame", lambda t: write_seq(t / "seq", frames=1), lambda t: ["vo", "--data", str(t / "seq"), "--out",
                                                                       str(t / "out")], 1,
     "{tmp}/seq: has 1 frame(s); pose errors need at least 2 (there is no motion to align or score)"),
    ("eval 1 frame", lambda t: write_seq(t / "seq", frames=1), lambda t: ["eval", "--ckpt", str(t / "x.pt"), "--data",
                                                                         str(t / "seq"), "--out", str(t / "out")], 1,
     "{tmp}/seq: has 1 frame(s); pose errors need at least 2"),
    ("export-colmap without poses", setup_no_poses,
     lambda t: ["export-colmap", str(t / "seq"), "--out", str(t / "out")], 1,
     "{tmp}/seq/poses.txt: the sequence has no poses (meta.json \"poses\": \"none\")"),
    ("export-colmap omnidirectional", lambda t: lens_seq(t, Lens("OMNIDIRECTIONAL", (-2e-3, 0, 0, 1, 0, 0))),
     lambda t: ["export-colmap", str(t / "seq"), "--out", str(t / "out")], 1,
     "{tmp}/seq: its camera model OMNIDIRECTIONAL has no exact COLMAP camera model"),
    ("predict --size 64x32", setup_seq, lambda t: predict(t, "--size", "64x32"), 1,
     "--size 64x32: the networks take sizes divisible by 32 and at least 64x64"),
    ("predict --size 32000x32000", setup_seq, lambda t: predict(t, "--size", "32000x32000"), 1,
     "predict at --size 32000x32000 with --batch 8 needs about 3906.2 GiB of memory; this machine has"),
    ("render memory names the --size", None, lambda t: render(t, "--size", "64x48", "--scene", scene(
        t, "[anatomy]\nrings = 100000\nsegments = 100000\n")), 1,
     "<command line>: the scene (camera 64 x 48 at spp 3, mesh 100000 x 100000, texture 2048 x 1024) needs about"),
    ("info empty path", None, lambda t: ["info", ""], 1, "path must not be empty"),
    ("pretrained random file", lambda t: (setup_seq(t), (t / "w.pt").write_bytes(b"random" * 100)),
     lambda t: train(t, "--pretrained", str(t / "w.pt")), 1, "{tmp}/w.pt: cannot read it as a torch weights file"),
    # -- issue 27: outputs (probes 10, 17, 18, 19)
    ("check --out its input", setup_seq, lambda t: ["check", str(t / "seq"), "--out", str(t / "seq")], 1,
     "--out {tmp}/seq is the input {tmp}/seq, which this command only reads; choose an --out outside it"),
    ("ablate --out inside its input", setup_seq,
     lambda t: ["ablate", "--train", str(t / "seq"), "--test", str(t / "seq"), "--out", str(t / "seq" / "abl")], 1,
     "--out {tmp}/seq/abl is inside the input {tmp}/seq"),
    ("preview -o a frame of its input", setup_seq,
     lambda t: ["preview", str(t / "seq"), "-o", str(t / "seq" / "rgb" / "000000.png"), "--overwrite"], 1,
     "-o {tmp}/seq/rgb/000000.png is inside the input {tmp}/seq"),
    ("predict --out inside its input", setup_seq,
     lambda t: ["predict", "--ckpt", str(t / "x.pt"), "--input", str(t / "seq"), "--out", str(t / "seq" / "p")], 1,
     "--out {tmp}/seq/p is inside the input {tmp}/seq"),
    ("eval --out inside its data", setup_seq,
     lambda t: ["eval", "--ckpt", str(t / "x.pt"), "--data", str(t / "seq"), "--out", str(t / "seq" / "ev")], 1,
     "--out {tmp}/seq/ev is inside the input {tmp}/seq"),
    ("dataset --out a sequence", setup_seq,
     lambda t: ["dataset", "--out", str(t / "seq"), "--n", "2", "--subjects", "1", "--quiet"], 1,
     "--out {tmp}/seq holds a sequence, not a dataset"),
    ("train --out a file", lambda t: (setup_seq(t), (t / "run").write_text("a file")), train, 1,
     "--out {tmp}/run: exists and is not a folder; --out names the run folder"),
    ("render --out a dangling link", lambda t: (t / "out").symlink_to(t / "gone"), render, 1,
     "{tmp}/out: is a symbolic link to {tmp}/gone, which does not exist; choose another --out"),
    ("vo --out a dangling link", lambda t: (setup_seq(t), (t / "out").symlink_to(t / "gone")),
     lambda t: ["vo", "--data", str(t / "seq"), "--out", str(t / "out")], 1,
     "{tmp}/out: is a symbolic link to {tmp}/gone, which does not exist"),
    ("refused eval leaves no folder", setup_seq,
     lambda t: ["eval", "--ckpt", str(t / "x.pt"), "--data", str(t / "seq"), "--out", str(t / "new" / "ev")], 1,
     "{tmp}/x.pt: checkpoint not found"),
    ("refused ablate leaves no ablate.json", setup_seq,
     lambda t: ["ablate", "--train", str(t / "seq"), "--test", str(t / "typo"), "--out", str(t / "abl"), "--quiet"],
     1, "{tmp}/typo: does not exist"),
]


def scene_bytes(tmp: Path) -> str:
    path = tmp / "bad.toml"
    path.write_bytes(b"[render]\nspp = 2 # \xff\xfe latin-1, not UTF-8\n")
    return str(path)


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_before_any_work(case, tmp_path, capsys):
    _, setup, argv, code, expected = case
    if setup:
        setup(tmp_path)
    args = argv(tmp_path)          # may write the scene file
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    try:
        rc = cli.main(args)
    except SystemExit as e:          # argparse
        rc = e.code
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == code, err
    last = err[-1] if code == 2 else err[0]          # argparse prints its usage first
    assert len(err) == 1 or code == 2, err
    prefix = "" if code == 2 else "endosim: error: "
    assert last.startswith(prefix + expected.format(tmp=tmp_path)), last
    after = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert after == before, "a refused command wrote something"


def test_train_device_cuda_without_cuda(tmp_path, capsys):
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    setup_seq(tmp_path)
    assert cli.main(train(tmp_path, "--device", "cuda")) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [err[0]] and err[0].startswith("endosim: error: --device cuda: CUDA is not available")
    assert not (tmp_path / "run").exists()


def test_overwrite_lets_export_colmap_replace_its_files(tmp_path, capsys):
    setup_out_file("cameras.txt")(tmp_path)
    (tmp_path / "out" / "notes.txt").write_text("kept")
    assert cli.main(["export-colmap", str(tmp_path / "seq"), "--out", str(tmp_path / "out"), "--overwrite"]) == 0
    assert (tmp_path / "out" / "cameras.txt").read_text().startswith("#")
    assert (tmp_path / "out" / "notes.txt").read_text() == "kept"      # not deleted, only not written


def test_preview_replaces_only_its_own_sheet(tmp_path, capsys):
    """The same preview again replaces its sheet; one of another sequence needs --overwrite."""
    setup_seq(tmp_path)
    write_seq(tmp_path / "other")
    sheet = tmp_path / "sheet.png"
    assert cli.main(["preview", str(tmp_path / "seq"), "-o", str(sheet)]) == 0
    assert sheet.read_bytes().startswith(b"\x89PNG")
    assert cli.main(["preview", str(tmp_path / "seq"), "-o", str(sheet)]) == 0
    assert cli.main(["preview", str(tmp_path / "other"), "-o", str(sheet)]) == 1
    assert "holds the output of `endosim preview` of" in capsys.readouterr().err
    assert cli.main(["preview", str(tmp_path / "other"), "-o", str(sheet), "--overwrite"]) == 0


def test_old_folder_without_depth_range_is_still_valid(tmp_path, capsys):
    """A sequence written before depth_range_mm existed: valid, checked against the default."""
    write_seq(tmp_path / "seq", depth_value=80.0)
    assert fmt.DEPTH_RANGE_KEY not in json.loads((tmp_path / "seq" / "meta.json").read_text())
    assert cli.main(["info", str(tmp_path / "seq")]) == 0
    assert "depth 80.0-80.0 mm" in capsys.readouterr().out


def test_failed_train_start_leaves_no_run_folder(tmp_path, capsys, monkeypatch):
    """A train that fails before its first checkpoint leaves no folder holding only log.jsonl."""
    from train import trainer

    def boom(*a, **k):
        raise trainer.NonFiniteLoss("non-finite loss at step 0 (test)")
    setup_seq(tmp_path)
    monkeypatch.setattr(trainer, "method_loss", boom)
    assert cli.main(train(tmp_path, "--steps-per-epoch", "1", "--size", "64x64", "--batch-size", "1")) == 1
    assert "non-finite loss" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_disk_full_names_the_file(tmp_path, capsys, monkeypatch):
    """ENOSPC inside a writer (np.save's f.write names no file) is reported with the file's name."""
    import errno

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")
    write_seq(tmp_path / "seq")
    monkeypatch.setattr(fmt.Image.Image, "save", full)
    assert cli.main(["preview", str(tmp_path / "seq"), "-o", str(tmp_path / "sheet.png")]) == 1
    assert capsys.readouterr().err.strip() == f"endosim: error: {tmp_path / 'sheet.png'}: No space left on device"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq"]       # no temporary file left


def test_weight_rules_name_every_loss_weight():
    """cli.train.WEIGHT_RULES (torch-free) covers exactly train.losses.LossWeights."""
    import dataclasses

    from cli import train as train_command
    from train.losses import LossWeights
    assert list(train_command.WEIGHT_RULES) == [f.name for f in dataclasses.fields(LossWeights)]


def test_export_colmap_keeps_a_fisheye_lens(tmp_path, capsys):
    """A fisheye sequence is exported as COLMAP's OPENCV_FISHEYE with its own k1..k4, not as a
    PINHOLE that drops the lens (issue 27, finding 6); real/colmap.py reads it back the same."""
    from real import colmap
    lens = Lens("OPENCV_FISHEYE", (0.02, -0.004, 0.001, 0.0))
    seq = lens_seq(tmp_path, lens)
    assert cli.main(["export-colmap", str(seq), "--out", str(tmp_path / "out")]) == 0
    camera = colmap.read_model(tmp_path / "out").cameras[1]
    assert camera.model == "OPENCV_FISHEYE" and camera.lens() == lens
    np.testing.assert_allclose(camera.K(), fmt.read_sequence(seq).K)


def test_info_into_a_closed_pipe_ends_quietly(tmp_path):
    """`endosim info SEQ | head -0`: the reader has gone before info prints; no "Broken pipe"
    error and no traceback, exit status 141 (128 + SIGPIPE) as a program SIGPIPE ended."""
    import os
    import subprocess
    import sys
    write_seq(tmp_path / "seq")
    root = Path(__file__).resolve().parent.parent
    read, write = os.pipe()
    os.close(read)                       # nobody will read stdout
    try:
        r = subprocess.run([sys.executable, "-m", "cli", "info", str(tmp_path / "seq")], stdout=write,
                           stderr=subprocess.PIPE, text=True, timeout=120,
                           env={**os.environ, "PYTHONPATH": str(root)})
    finally:
        os.close(write)
    assert (r.returncode, r.stderr) == (141, "")
