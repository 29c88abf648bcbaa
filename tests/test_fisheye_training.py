"""Training on distorted frames: train.geometry.LensCamera projects through the lens (against
endosim.lens, itself checked against cv2.fisheye and the OCamCalib equations), and all three
methods train on a tiny 160-degree fisheye sequence."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import FISHEYE_CAMERA
from endosim import EndosimError, lens as L
from sim import camera
from smoke_training import SMOKE_DESCENT, loss_ratio
from test_trainer import LEARNT
from train import trainer
from train.config import make_config
from train.geometry import LensCamera, backproject, project
from train.trainer import train


def lens_camera(K, lens, size_src, size_out):
    cam = L.radial_camera(K, lens, size_src, size_out)
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64)[None]   # noqa: E731
    return LensCamera(t(cam["rays"]).permute(0, 3, 1, 2), t(cam["radial"]), t(cam["theta_max"]), t(cam["affine"]))


@pytest.mark.parametrize("model, params", [("opencv_fisheye", FISHEYE_CAMERA["lens_params"]),
                                           ("omnidirectional", (-0.2, 0.01, -0.002))])
def test_lens_camera_projects_through_the_lens(model, params):
    K, lens = camera.model_camera(64, 48, 160.0, model, "x", params)
    cam = lens_camera(K, lens, (64, 48), (32, 24))           # resized, as the trainer does
    depth = torch.full((1, 1, 24, 32), 20.0, dtype=torch.float64)
    X = backproject(depth, cam)
    uv, seen = project(X, cam)
    v, u = np.mgrid[0:24, 0:32]
    np.testing.assert_allclose(uv[0, 0].numpy(), u, atol=2e-4)   # a pixel's point lands on it
    np.testing.assert_allclose(uv[0, 1].numpy(), v, atol=2e-4)
    assert (seen > 0).all()
    assert (X[0, 2] < 0).any() == (model == "opencv_fisheye")   # the fisheye's corners look behind
    # moved points: the same pixels as endosim.lens at the source size, resized by u' = (u + .5) / 2 - .5
    T = torch.eye(4, dtype=torch.float64)
    T[:3, 3] = torch.tensor([1.5, -2.0, 3.0])
    Xs = X[0].reshape(3, -1).T + T[:3, 3]
    ref = (L.project_rays(Xs.numpy(), K, lens) + 0.5) / 2 - 0.5
    ours, _ = project(Xs.T.reshape(1, 3, 24, 32), cam)
    ok = np.isfinite(ref).all(1)
    np.testing.assert_allclose(ours[0].reshape(2, -1).T.numpy()[ok], ref[ok], atol=2e-4)
    # beyond the lens's fold: flagged, never a pixel
    behind = torch.tensor([[[[0.0]], [[0.0]], [[-1.0]]]], dtype=torch.float64)
    folding = camera.model_camera(64, 48, 120.0, "opencv_fisheye", "x", (-0.2, 0.0, 0.0, 0.0))
    _, flag = project(behind, lens_camera(*folding, (64, 48), (64, 48)))
    assert flag.item() < 0


@pytest.mark.stack_sensitive
@pytest.mark.parametrize("method", ["self", "direct", "generalized"])
def test_every_method_trains_on_a_fisheye_sequence(tiny_fisheye, tmp_path, method):
    # test_trainer's smoke measure and threshold; its margins are measured there
    assert loss_ratio(method, tiny_fisheye, 0, tmp_path / "run", **SMOKE_DESCENT) < LEARNT


def test_pinhole_and_fisheye_sequences_do_not_mix(tiny_fisheye, tiny_seq):
    from train.data import TripletDataset
    with pytest.raises(EndosimError, match="one kind of camera"):
        TripletDataset([tiny_seq, tiny_fisheye])


def test_eval_across_camera_kinds_says_how_depth_was_read(tiny_fisheye, tiny_seq, tmp_path):
    """A pinhole checkpoint scored on fisheye frames (and back): metrics.json records both
    cameras, a note says the prediction is read as the test data's depth kind, and a wide-angle
    test sequence gets the field-angle split at the given angle."""
    from train.evaluate import evaluate
    runs = {}
    for name, data in (("pinhole", tiny_seq), ("fisheye", tiny_fisheye)):
        cfg = make_config("direct", [str(data)], "smoke", epochs=1, steps_per_epoch=2)
        train(cfg, tmp_path / name, progress=False)
        runs[name] = tmp_path / name / trainer.CHECKPOINT
    assert torch.load(runs["fisheye"], weights_only=False)["camera"] == "OPENCV_FISHEYE"
    r = evaluate(runs["pinhole"], [tiny_fisheye], tmp_path / "p_on_f", figures=False, half_fov_deg=40.0)
    assert r.trained_camera == "PINHOLE" and r.half_fov_deg == 40.0
    entry = r.sequences[tiny_fisheye.name]
    assert entry["camera"] == "OPENCV_FISHEYE" and entry["depth_kind"] == "range"
    assert "Trained on PINHOLE frames, evaluated on OPENCV_FISHEYE" in r.camera_note
    fa = entry["field_angle"]
    assert fa["half_fov_deg"] == 40.0 and fa["inner"]["pixels"] > 0 and fa["outer"]["pixels"] > 0
    assert fa["inner"]["pixels"] + fa["outer"]["pixels"] == entry["depth_groups"][0]["valid"]
    md = (tmp_path / "p_on_f" / "metrics.md").read_text()
    assert md.startswith("Trained on PINHOLE") and "| direct | seq | theta > 40 deg, sequence scale |" in md
    back = evaluate(runs["fisheye"], [tiny_seq], tmp_path / "f_on_p", figures=False)
    assert "Trained on OPENCV_FISHEYE frames, evaluated on PINHOLE" in back.camera_note
    assert "field_angle" not in back.sequences[tiny_seq.name]
    same = evaluate(runs["fisheye"], [tiny_fisheye], tmp_path / "f_on_f", figures=False)
    assert same.camera_note == "" and "field_angle" in same.sequences[tiny_fisheye.name]
    # a checkpoint from before the camera was recorded: read from its training data's meta.json
    state = torch.load(runs["pinhole"], weights_only=False)
    del state["camera"]
    torch.save(state, tmp_path / "old.pt")
    assert evaluate(tmp_path / "old.pt", [tiny_fisheye], tmp_path / "old", figures=False).trained_camera == "PINHOLE"


def test_lens_camera_projects_points_at_and_beyond_the_fold_in_float32():
    """A point at theta_max (or past it) interpolates the table's last interval, is flagged
    unseen past it, and never indexes past the table (float32 put pos at n - 1 exactly)."""
    K, lens = camera.model_camera(64, 48, 160.0, "opencv_fisheye", "x", FISHEYE_CAMERA["lens_params"])
    cam = L.radial_camera(K, lens, (64, 48))
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)[None]   # noqa: E731
    lc = LensCamera(t(cam["rays"]).permute(0, 3, 1, 2), t(cam["radial"]), t(cam["theta_max"]), t(cam["affine"]))
    theta = torch.tensor([cam["theta_max"], cam["theta_max"] * 1.01, 3.1], dtype=torch.float32)
    X = torch.stack([torch.sin(theta), torch.zeros_like(theta), torch.cos(theta)])[None, :, :, None]   # (1, 3, 3, 1)
    uv, signed = lc.project(X)
    assert torch.isfinite(uv).all()
    u_end = cam["affine"][0, 0] * cam["radial"][-1] + cam["affine"][0, 2]
    assert float(uv[0, 0, 0, 0]) == pytest.approx(u_end, rel=1e-5)          # at the fold: the table's end
    assert (signed[0, 0, 1:] < 0).all()                                    # beyond it: unseen
