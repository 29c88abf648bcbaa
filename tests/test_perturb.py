"""endosim perturb: every error's size measured back from the reference it wrote, the frame
each is applied in, the seed's streams, the frames left as they were, the record in
meta.json; `endosim check` flags the bigger perturbations and passes an unperturbed copy."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import minimize_scalar
from scipy.spatial.transform import Rotation

from cli import main
from endosim import format as fmt
from endosim.validate import validate
from endosim.writer import write_sequence
from real.perturb import DRIFT_FRAMES, blur_depth

FX = 20.0


def synthetic(path: Path, n: int, turning: bool = True, size: tuple[int, int] = (24, 16)) -> Path:
    """n frames of W x H px without rendering: grey images, a corrugated surface 26-34 mm
    away with a 3 x 4 px hole of no depth, and a camera that moves (and turns, unless told
    not to) along a curve."""
    W, H = size
    v, u = np.mgrid[0:H, 0:W]
    rgb = np.full((H, W, 3), 128, np.uint8)
    poses = np.repeat(np.eye(4)[None], n, axis=0)
    axis = np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])
    for i in range(n):
        if turning:
            poses[i, :3, :3] = Rotation.from_rotvec(axis * 0.02 * i).as_matrix()
        poses[i, :3, 3] = [0.5 * i, 0.1 * i, 2 * math.sin(i / 30)]

    def depth(i):
        d = (30 + 3 * np.sin(2 * np.pi * (u + i) / 6) + 1 * np.cos(2 * np.pi * v / 5)).astype(np.float32)
        d[2:5, 3:7] = 0
        return d
    K = [[FX, 0, (W - 1) / 2], [0, FX, (H - 1) / 2], [0, 0, 1]]
    meta = fmt.make_meta(frames=n, width=W, height=H, K=K, fps=30.0, light={"mode": "flat"},
                         source={"generator": "tests/test_perturb.py"})
    return write_sequence(path, rgbs=(rgb for _ in range(n)), depths=(depth(i) for i in range(n)),
                          timestamps=np.arange(n) / 30.0, poses=poses, meta=meta)


N = 300         # frames of the long sequence: the pose noise's sizes are measured over them
DRAWS = 20_000  # poses the drawing itself is measured over (no files: seconds)


@pytest.fixture(scope="module")
def long_seq(tmp_path_factory):
    return synthetic(tmp_path_factory.mktemp("perturb") / "seq", N)


@pytest.fixture(scope="module")
def depth_seq(tmp_path_factory):
    """40 frames of 48 x 32 px: 61 000 valid depth pixels to measure the depth errors over."""
    return synthetic(tmp_path_factory.mktemp("perturb_depth") / "seq", 40, size=(48, 32))


def perturbed(src: Path, out: Path, *flags: str) -> fmt.Sequence:
    assert main(["perturb", str(src), "--out", str(out), "--quiet", *flags]) == 0
    validate(out)
    return fmt.read_sequence(out)


def angle_deg(R: np.ndarray) -> np.ndarray:
    """The rotation angle of each (..., 3, 3) in degrees."""
    return np.degrees(np.linalg.norm(Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec(), axis=1))


def test_the_pose_noise_drawn_has_its_rms_size():
    """Over 20 000 poses the RMS angle and length of the drawn errors are the sizes asked for
    within the sampling error: the squared length of an isotropic normal vector is sigma^2 / 3
    chi^2_3, so the RMS over n has a relative sd of 1 / sqrt(6 n), 0.29 % here; allowed 4.5 of
    them, 1.3 %. The mean error is 0 (no bias in any axis)."""
    from real.perturb import Perturbation, perturb_poses
    poses = np.repeat(np.eye(4)[None], DRAWS, axis=0)
    out, drawn = perturb_poses(poses, Perturbation(rot_noise_deg=2.0, trans_noise_mm=0.5), seed=11)
    tol = 4.5 / math.sqrt(6 * DRAWS)
    assert float(np.sqrt((angle_deg(out[:, :3, :3]) ** 2).mean())) == pytest.approx(2.0, rel=tol)
    assert float(np.sqrt((out[:, :3, 3] ** 2).sum(1).mean())) == pytest.approx(0.5, rel=tol)
    assert drawn["rot_noise_rms_deg"] == pytest.approx(2.0, rel=tol)
    rotvec = Rotation.from_matrix(out[:, :3, :3]).as_rotvec()
    assert np.abs(rotvec.mean(0)).max() < 4.5 * math.radians(2.0) / math.sqrt(3 * DRAWS)
    assert np.abs(out[:, :3, 3].mean(0)).max() < 4.5 * 0.5 / math.sqrt(3 * DRAWS)


def test_pose_noise_is_what_poses_txt_carries_and_is_applied_in_the_camera_frame(long_seq, tmp_path):
    """Measured from the written poses.txt: the RMS angle of inv(P_i) P'_i is the RMS meta.json
    records as drawn, and --rot-noise-deg within the sampling error of N frames (relative sd
    1 / sqrt(6 N), 2.4 %; allowed 4.5 of them); rotation noise turns each camera about its own
    centre (the centres stay put); translation noise moves it, the rotations left as they were."""
    src = fmt.read_sequence(long_seq)
    tol = 4.5 / math.sqrt(6 * N)
    rot = perturbed(long_seq, tmp_path / "rot", "--rot-noise-deg", "2", "--seed", "3")
    err = np.linalg.inv(src.poses) @ rot.poses
    rms = float(np.sqrt((angle_deg(err[:, :3, :3]) ** 2).mean()))
    assert rms == pytest.approx(2.0, rel=tol)
    assert rms == pytest.approx(rot.meta["source"]["drawn"]["rot_noise_rms_deg"], rel=1e-9)
    assert np.abs(rot.poses[:, :3, 3] - src.poses[:, :3, 3]).max() < 1e-9        # about the camera's centre
    trans = perturbed(long_seq, tmp_path / "trans", "--trans-noise-mm", "0.5", "--seed", "3")
    moved = np.linalg.norm(trans.poses[:, :3, 3] - src.poses[:, :3, 3], axis=1)
    rms = float(np.sqrt((moved ** 2).mean()))
    assert rms == pytest.approx(0.5, rel=tol)
    assert rms == pytest.approx(trans.meta["source"]["drawn"]["trans_noise_rms_mm"], rel=1e-9)
    assert np.abs(trans.poses[:, :3, :3] - src.poses[:, :3, :3]).max() < 1e-12
    # in the camera frame: frame i's error, in its own axes, is isotropic (each axis 1/3 of the power)
    local = np.einsum("nji,nj->ni", src.poses[:, :3, :3], trans.poses[:, :3, 3] - src.poses[:, :3, 3])
    assert (local ** 2).mean(0) / (moved ** 2).mean() == pytest.approx([1 / 3] * 3, abs=0.1)


def test_drift_is_a_fixed_error_per_step_that_adds_up_over_100_frames(long_seq, tmp_path):
    """Every step's error inv(T) T' is drift / 100 in angle and length; on a camera that does
    not turn the error 100 frames on is the drift itself."""
    src = fmt.read_sequence(long_seq)
    out = perturbed(long_seq, tmp_path / "d", "--drift-deg", "5", "--drift-mm", "3", "--seed", "1")
    T = np.linalg.inv(src.poses[:-1]) @ src.poses[1:]
    T2 = np.linalg.inv(out.poses[:-1]) @ out.poses[1:]
    step = np.linalg.inv(T) @ T2
    assert np.allclose(angle_deg(step[:, :3, :3]), 5 / DRIFT_FRAMES, atol=1e-9)
    assert np.allclose(np.linalg.norm(step[:, :3, 3], axis=1), 3 / DRIFT_FRAMES, atol=1e-9)
    drawn = out.meta["source"]["drawn"]
    assert np.allclose(Rotation.from_matrix(step[0, :3, :3]).as_rotvec() / math.radians(5 / DRIFT_FRAMES),
                       drawn["drift_axis"], atol=1e-6)
    straight = synthetic(tmp_path / "straight", DRIFT_FRAMES + 1, turning=False)
    for flag, size, measure in (("--drift-deg", 5.0, lambda e: angle_deg(e[:3, :3])[0]),
                                ("--drift-mm", 3.0, lambda e: np.linalg.norm(e[:3, 3]))):
        s = fmt.read_sequence(straight)
        p = perturbed(straight, tmp_path / flag.strip("-"), flag, str(size))
        assert measure(np.linalg.inv(s.poses[DRIFT_FRAMES]) @ p.poses[DRIFT_FRAMES]) == pytest.approx(size, abs=1e-9)
        assert np.abs(p.poses[0] - s.poses[0]).max() == 0            # the first frame is the anchor


def test_scale_scales_translations_and_depth_together(depth_seq, tmp_path):
    src = fmt.read_sequence(depth_seq)
    out = perturbed(depth_seq, tmp_path / "s", "--scale", "1.25")
    assert np.abs(out.poses[:, :3, 3] - 1.25 * src.poses[:, :3, 3]).max() < 1e-9
    assert np.abs(out.poses[:, :3, :3] - src.poses[:, :3, :3]).max() < 1e-12
    for i in (0, 7, 39):
        assert np.allclose(out.depth(i), 1.25 * src.depth(i), rtol=1e-6, atol=0)


def test_depth_noise_bias_and_holes_have_their_size(depth_seq, tmp_path):
    """Noise: the sd of log(d' / d) over every valid pixel of every frame is --depth-noise
    within its sampling error (relative sd 1 / sqrt(2 n), n = 61 000 pixels: 0.29 %; allowed
    4.5 of them), its mean 0;
    bias: d' - d is the bias at every valid pixel; holes: exactly round(f * valid) of each
    frame's valid pixels become 0, the count meta.json records; no invalid pixel gains depth."""
    src = fmt.read_sequence(depth_seq)
    noisy = perturbed(depth_seq, tmp_path / "n", "--depth-noise", "0.05", "--seed", "2")
    logs = []
    for i in range(len(src)):
        d, e = src.depth(i), noisy.depth(i)
        assert np.array_equal(e > 0, d > 0)
        logs.append(np.log(e[d > 0] / d[d > 0]))
    logs = np.concatenate(logs)
    assert logs.std() == pytest.approx(0.05, rel=4.5 / math.sqrt(2 * logs.size))
    assert abs(logs.mean()) < 4.5 * 0.05 / math.sqrt(logs.size)
    biased = perturbed(depth_seq, tmp_path / "b", "--depth-bias-mm", "-2.5")
    for i in (0, 30):
        d = src.depth(i)
        assert np.allclose(biased.depth(i)[d > 0] - d[d > 0], -2.5, atol=1e-5) and (biased.depth(i)[d == 0] == 0).all()
    holed = perturbed(depth_seq, tmp_path / "h", "--holes", "0.3", "--seed", "4")
    counts = holed.meta["source"]["drawn"]["holes"]
    for i in (0, 1, 39):
        d, e = src.depth(i), holed.depth(i)
        made = int(((d > 0) & (e == 0)).sum())
        assert made == round(0.3 * (d > 0).sum()) == counts[i] and (e[d == 0] == 0).all()
        assert np.array_equal(e[e > 0], d[e > 0])           # the others untouched


def test_blur_has_its_width_on_the_surface(depth_seq, tmp_path):
    """The Gaussian that best maps a frame's depth onto the written one (fitted over sigma)
    is --depth-blur-mm wide on the surface: sigma_px * median depth / fx."""
    src = fmt.read_sequence(depth_seq)
    out = perturbed(depth_seq, tmp_path / "blur", "--depth-blur-mm", "2")
    for i in (0, 5, 11):
        d, e = src.depth(i), out.depth(i)
        fit = minimize_scalar(lambda s: float(((blur_depth(d, s) - e)[d > 0] ** 2).sum()), bounds=(0.2, 6),
                              method="bounded", options={"xatol": 1e-6})
        sigma_mm = fit.x * float(np.median(d[d > 0])) / FX
        assert sigma_mm == pytest.approx(2.0, rel=1e-3)
        assert fit.x == pytest.approx(out.meta["source"]["drawn"]["blur_px"][i], rel=1e-3)
        assert (e[d == 0] == 0).all()
        assert np.abs(e - d)[d > 0].max() > 0.5                  # it did blur: the corrugation is 2-6 px


def test_the_copy_keeps_the_frames_and_records_the_perturbation(tmp_path):
    src = synthetic(tmp_path / "src", 30)
    out = perturbed(src, tmp_path / "p", "--rot-noise-deg", "1", "--depth-noise", "0.02", "--seed", "9")
    for i in (0, 29):
        a, b = fmt.rgb_path(src, i), fmt.rgb_path(out.path, i)
        assert os.path.samefile(a, b) or a.read_bytes() == b.read_bytes()
    source = out.meta["source"]
    assert source["perturbation"]["rot_noise_deg"] == 1.0 and source["perturbation"]["depth_noise"] == 0.02
    assert source["seed"] == 9 and source["source_folder"] == str(src.resolve())
    assert source["of"] == {"generator": "tests/test_perturb.py"}
    assert {k: v for k, v in out.meta.items() if k != "source"} == \
        {k: v for k, v in fmt.read_meta(src).items() if k != "source"}
    # each kind from its own stream: adding depth noise leaves the pose noise as it was
    alone = perturbed(src, tmp_path / "alone", "--rot-noise-deg", "1", "--seed", "9")
    assert (alone.path / "poses.txt").read_bytes() == (out.path / "poses.txt").read_bytes()
    other = perturbed(src, tmp_path / "other", "--rot-noise-deg", "1", "--seed", "10")
    assert (other.path / "poses.txt").read_bytes() != (out.path / "poses.txt").read_bytes()
    # the same command again gives the same files; other options on that --out need --overwrite
    before = (out.path / "poses.txt").read_bytes(), fmt.depth_path(out.path, 3).read_bytes()
    perturbed(src, tmp_path / "p", "--rot-noise-deg", "1", "--depth-noise", "0.02", "--seed", "9")
    assert ((out.path / "poses.txt").read_bytes(), fmt.depth_path(out.path, 3).read_bytes()) == before
    assert main(["perturb", str(src), "--out", str(tmp_path / "p"), "--quiet", "--holes", "0.1"]) == 1
    perturbed(src, tmp_path / "p", "--holes", "0.1", "--overwrite")
    # no options: the references as they were
    same = perturbed(src, tmp_path / "same")
    assert (same.path / "poses.txt").read_bytes() == (Path(src) / "poses.txt").read_bytes()
    assert all(fmt.depth_path(same.path, i).read_bytes() == fmt.depth_path(src, i).read_bytes() for i in range(30))


@pytest.mark.parametrize("flags, message", [
    (["--holes", "1"], "--holes must be in [0, 1), got 1.0"),
    (["--scale", "0"], "--scale must be a finite number > 0, got 0.0"),
    (["--rot-noise-deg", "-1"], "--rot-noise-deg must be a finite number >= 0, got -1.0"),
    (["--depth-noise", "nan"], "--depth-noise must be a finite number >= 0, got nan"),
    (["--depth-bias-mm", "-30"], "--depth-bias-mm -30 makes depth <= 0 (the least depth of"),
    (["--seed", "-1"], "--seed must be an integer in")])
def test_bad_values_are_one_line_before_any_work(tmp_path, capsys, flags, message):
    src = synthetic(tmp_path / "src", 3)
    out = tmp_path / "out"
    assert main(["perturb", str(src), "--out", str(out), "--quiet", *flags]) == 1
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_a_reference_the_sequence_lacks_and_an_out_inside_it_are_refused(tmp_path, capsys):
    src = synthetic(tmp_path / "src", 3)
    meta = fmt.read_meta(src)
    fmt.write_meta(src, {**meta, "poses": "none"})
    (src / "poses.txt").unlink()
    assert main(["perturb", str(src), "--out", str(tmp_path / "o"), "--quiet", "--drift-mm", "1"]) == 1
    assert "has no poses" in capsys.readouterr().err
    assert main(["perturb", str(src), "--out", str(src / "inside"), "--quiet"]) == 1
    assert "is inside the input" in capsys.readouterr().err
    assert not (tmp_path / "o").exists() and not (src / "inside").exists()


def test_check_flags_the_bigger_perturbations_and_passes_a_copy(tiny_seq, tmp_path):
    """endosim check on tiny_seq's copies. Measured (seed 0): photometric true / perturbed at
    most 1.14 (3 degrees of rotation noise), 1.37 (1 mm of translation noise), 1.38 (drift of 20
    degrees and 20 mm per 100 frames), against 1.02 for `inconsistent`; depth noise of 0.1: the
    depth disagreement is 9.2 % of the depth (1 % is `suspect`); a 5 mm bias: a 5 % focal
    misreading agrees 0.84 as badly (below 0.95: `suspect`). A copy, and a copy scaled by 1.3
    (a similarity: every warp the same), give the unperturbed numbers: consistent (as do 30 %
    holes, which remove depth rather than falsify it: not run here)."""
    from endosim.check import check_sequence

    def statuses(*flags):
        out = tmp_path / "_".join(f.strip("-") for f in flags) if flags else tmp_path / "copy"
        assert main(["perturb", str(tiny_seq), "--out", str(out), "--quiet", *flags]) == 0
        r = check_sequence(out)
        return r["photometric"]["verdict"].status, r["depth"]["verdict"].status

    for flags in ((), ("--scale", "1.3")):
        assert statuses(*flags) == ("consistent", "consistent"), flags
    found = {flags[0]: statuses(*flags) for flags in (
        ("--rot-noise-deg", "3"), ("--trans-noise-mm", "1"), ("--drift-deg", "20", "--drift-mm", "20"),
        ("--depth-noise", "0.1"), ("--depth-bias-mm", "5"))}
    assert all(s != ("consistent", "consistent") for s in found.values()), found
    assert found["--rot-noise-deg"][0] == found["--trans-noise-mm"][0] == found["--drift-deg"][0] == "inconsistent"
    assert found["--depth-noise"][1] == "suspect"
