"""`endosim import frames`: real images without ground truth -> a sequence that declares none,
and what info, preview and train make of it."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

import cli
from endosim import EndosimError, format as fmt
from real.frames import import_frames

W, H = 64, 64
K_ARG = "50,50,31.5,31.5"


def write_frames(folder, names=("img_1.png", "img_2.jpg", "img_10.png", "img_3.png", "img_4.png")):
    folder.mkdir(parents=True, exist_ok=True)
    v, u = np.mgrid[0:H, 0:W]
    made = {}
    for k, name in enumerate(names):
        rgb = np.stack([(u * 3 + 10 * k) % 256, (v * 2) % 256, np.full_like(u, 20 * k)], -1).astype(np.uint8)
        Image.fromarray(rgb).save(folder / name, quality=98)
        made[name] = rgb
    (folder / "notes.txt").write_text("not a frame")
    return made


def test_cli_import_frames_info_preview(tmp_path, capsys):
    src, out = tmp_path / "video", tmp_path / "seq"
    made = write_frames(src)
    assert cli.main(["import", "frames", str(src), "--K", K_ARG, "--out", str(out), "--fps", "25", "--quiet"]) == 0
    assert "wrote 5 frames 64x64" in capsys.readouterr().out
    s = fmt.read_sequence(out)
    assert not s.has_depth and not s.has_poses
    assert s.meta["depth"] == "none" and s.meta["poses"] == "none" and s.meta["version"] == 1
    assert not (out / "depth").exists() and not (out / "poses.txt").exists()
    np.testing.assert_array_equal(s.K, [[50, 0, 31.5], [0, 50, 31.5], [0, 0, 1]])
    # natural name order: img_1, img_2, img_3, img_4, img_10
    order = ["img_1.png", "img_2.jpg", "img_3.png", "img_4.png", "img_10.png"]
    assert s.meta["source"]["frame_files"] == order
    np.testing.assert_array_equal(s.rgb(0), made["img_1.png"])
    np.testing.assert_array_equal(s.rgb(4), made["img_10.png"])
    assert np.abs(s.rgb(1).astype(int) - made["img_2.jpg"]).mean() < 3      # JPEG: lossy
    np.testing.assert_allclose(s.timestamps, np.arange(5) / 25)

    assert cli.main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert f"{out}: valid" in text and "no poses, no depth" in text

    sheet = tmp_path / "sheet.png"
    assert cli.main(["preview", str(out), "-o", str(sheet), "--frames", "2"]) == 0
    img = np.asarray(Image.open(sheet))
    panel = img[:H, W:2 * W]
    assert img.shape[1] == 2 * W
    assert (panel == 40).all(axis=-1).mean() > 0.8 and (panel > 200).any()    # blank, with "no depth" written


@pytest.mark.parametrize("damage, where", [
    ("size", r"img_3\.png: size 32x64, but img_1\.png is 64x64"),
    ("empty", r"video: no \.png or \.jpg images"),
    ("centre", r"--K: principal point \(80, 31\.5\) is outside the 64x64 images"),
])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys, damage, where):
    src, out = tmp_path / "video", tmp_path / "seq"
    write_frames(src)
    k = K_ARG
    if damage == "size":
        Image.fromarray(np.zeros((64, 32, 3), np.uint8)).save(src / "img_3.png")
    elif damage == "empty":
        for p in src.iterdir():
            p.unlink()
    elif damage == "centre":
        k = "50,50,80,31.5"
    assert cli.main(["import", "frames", str(src), "--K", k, "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("endosim: error:")
    assert __import__("re").search(where, err[0]), err[0]
    assert not out.exists()


def test_training_self_accepts_frames_and_direct_refuses_naming_the_sequence(tmp_path):
    from train.config import make_config
    from train.trainer import train
    src = tmp_path / "video"
    write_frames(src)
    seq = import_frames(src, tmp_path / "seq", K=(50, 50, 31.5, 31.5), progress=False)
    for method in ("direct", "generalized"):
        cfg = make_config(method, [str(seq)], "smoke")
        with pytest.raises(EndosimError, match=rf"{seq}: has no ground-truth depth or poses .*; "
                                               rf"method {method} needs both, method self needs neither") as e:
            train(cfg, tmp_path / f"run_{method}", device="cpu", progress=False)
        assert "\n" not in str(e.value)
        assert not (tmp_path / f"run_{method}").exists()
    summary = train(make_config("self", [str(seq)], "smoke", steps_per_epoch=1), tmp_path / "run_self",
                    device="cpu", progress=False)
    assert summary["steps"] == 1 and np.isfinite(summary["terms"]["total"])
    assert summary["depth_scale"] == 1.0


def test_triplets_of_frames_have_zero_depth_and_identity_poses(tmp_path):
    from train.data import TripletDataset
    src = tmp_path / "video"
    write_frames(src)
    seq = import_frames(src, tmp_path / "seq", K=(50, 50, 31.5, 31.5), progress=False)
    item = TripletDataset([seq], size=(64, 64))[0]
    assert float(item["depth"].abs().max()) == 0.0
    np.testing.assert_array_equal(item["T_prev_t"].numpy(), np.eye(4))


def test_eval_and_vo_refuse_sequences_without_references(tmp_path, capsys):
    """Scoring against placeholder zeros and identities would be a silent wrong result."""
    from train.config import make_config
    from train.trainer import train
    src = tmp_path / "video"
    write_frames(src)
    seq = import_frames(src, tmp_path / "seq", K=(50, 50, 31.5, 31.5), progress=False)
    train(make_config("self", [str(seq)], "smoke", steps_per_epoch=1), tmp_path / "run", device="cpu",
          progress=False)
    for argv, why in ((["eval", "--ckpt", str(tmp_path / "run" / "last.pt")], "eval scores against both"),
                      (["vo"], "vo scores its trajectory against the reference poses")):
        out = tmp_path / f"out_{argv[0]}"
        assert cli.main(argv + ["--data", str(seq), "--out", str(out)]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"{seq}: has no ground-truth" in err[0] and why in err[0]
        assert not out.exists()
    # predict needs no reference: it accepts the frames and writes depth and poses for them
    assert cli.main(["predict", "--ckpt", str(tmp_path / "run" / "last.pt"), "--input", str(seq),
                     "--out", str(tmp_path / "pred"), "--quiet"]) == 0, capsys.readouterr().err
    pred = fmt.read_sequence(tmp_path / "pred")
    assert pred.has_depth and pred.has_poses and len(pred) == 5
    assert "reference" not in pred.meta["source"]["predicted_by"]
