"""Tests for sim.generate (generate_sequence, srgb_encode) and sim.dataset.subject_plan."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from conftest import small_config
from endosim import EndosimError, config, format as fmt
from endosim.format import FormatError
from endosim.validate import validate
from sim import camera
from sim.dataset import subject_plan
from sim.generate import generate_sequence, srgb_encode

N = 5      # frames per test sequence
SEED = 7


def render(out: Path, seed: int = SEED, frames: int = N, cfg=None, **kw):
    return generate_sequence(cfg or small_config(), seed, out, frames, progress=False, **kw)


def files_of(seq: Path) -> list[str]:
    """Relative names of every file under seq (hidden ones included)."""
    return sorted(str(p.relative_to(seq)) for p in seq.rglob("*") if p.is_file())


def assert_same_bytes(a: Path, b: Path) -> None:
    names = files_of(a)
    assert names == files_of(b)
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def hidden_litter(seq: Path) -> list[str]:
    return [str(p) for d in (fmt.RGB_DIR, fmt.DEPTH_DIR) if (seq / d).is_dir()
            for p in (seq / d).iterdir() if p.name.startswith(".")]


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The small scene rendered once in full: N frames, seed SEED."""
    out = tmp_path_factory.mktemp("ref") / "seq"
    report = render(out)
    assert report.rendered == N
    return out


# --------------------------------------------------------------------------------------------
# A fresh render


def test_report_and_files(reference):
    assert not fmt.is_incomplete(reference)
    summary = validate(reference)
    assert summary["frames"] == N
    assert (summary["width"], summary["height"]) == (64, 56)
    assert summary["has_mesh"]
    names = files_of(reference)
    assert names == sorted(["meta.json", "poses.txt", "mesh.ply"]
                           + [f"rgb/{i:06d}.png" for i in range(N)]
                           + [f"depth/{i:06d}.npy" for i in range(N)])


def test_frames_have_the_format_shapes_and_values(reference):
    seq = fmt.read_sequence(reference)
    assert len(seq) == N
    for i in range(N):
        rgb, depth = seq.rgb(i), seq.depth(i)
        assert rgb.shape == (56, 64, 3) and rgb.dtype == np.uint8
        assert depth.shape == (56, 64) and depth.dtype == np.float32
        assert np.isfinite(depth).all() and (depth >= 0).all()
        # the camera is inside a closed stomach: the wall is seen through (nearly) every pixel
        assert (depth > 0).mean() > 0.9
        assert rgb.max() > 0 and rgb.std() > 0


def test_meta_json_content(reference):
    cfg = small_config()
    meta = json.loads((reference / "meta.json").read_text())
    assert meta["format"] == "endosim-sequence"
    assert meta["version"] == fmt.FORMAT_VERSION == 1
    assert meta["frames"] == N
    assert (meta["width"], meta["height"]) == (cfg.camera.width, cfg.camera.height)
    assert meta["fps"] == cfg.trajectory.fps
    K = np.array(meta["K"])
    np.testing.assert_allclose(K, camera.intrinsics(64, 56, cfg.camera.fov_deg))
    assert K[0, 2] == (64 - 1) / 2 and K[1, 2] == (56 - 1) / 2
    fx = 0.5 * 64 / math.tan(math.radians(cfg.camera.fov_deg) / 2)
    assert K[0, 0] == pytest.approx(fx) and K[1, 1] == pytest.approx(fx)
    assert meta["depth_unit"] == "mm"
    assert meta["camera_axes"] == "opencv"
    assert meta["pose"] == "camera-to-world"
    assert meta["source"]["seed"] == SEED
    assert meta["source"]["config"] == config.to_dict(cfg)
    assert config.from_dict(meta["source"]["config"]) == cfg     # reproducible from its own files
    assert "generator" in meta["source"] and "versions" in meta["source"]
    assert meta["light"]["mode"] == "spot"
    assert len(meta["exposures"]) == N and min(meta["exposures"]) > 0
    assert meta["light"]["spp"] == cfg.render.spp


def test_poses_txt_has_one_line_per_frame(reference):
    lines = (reference / "poses.txt").read_text().splitlines()
    assert len(lines) == N
    assert all(len(line.split()) == 8 for line in lines)
    t = np.array([float(line.split()[0]) for line in lines])
    np.testing.assert_allclose(t, np.arange(N) / small_config().trajectory.fps, rtol=0, atol=1e-12)
    seq = fmt.read_sequence(reference)
    np.testing.assert_array_equal(seq.timestamps, t)
    assert seq.poses.shape == (N, 4, 4)


def test_flat_light_has_unit_exposure(tmp_path):
    out = tmp_path / "flat"
    render(out, frames=2, cfg=small_config("stomach_flat"))
    meta = fmt.read_meta(out)
    assert meta["light"]["mode"] == "flat"
    assert meta["exposures"] == [1.0, 1.0]
    assert "intensity" not in meta["light"]
    validate(out)


# --------------------------------------------------------------------------------------------
# Determinism


def test_same_seed_and_config_give_identical_files(reference, tmp_path):
    again = tmp_path / "again"
    render(again)
    assert_same_bytes(reference, again)   # every file, rgb/*.png and meta.json included
    a, b = fmt.read_sequence(reference), fmt.read_sequence(again)
    np.testing.assert_array_equal(a.poses, b.poses)
    for i in range(N):
        np.testing.assert_array_equal(a.depth(i), b.depth(i))


@pytest.mark.parametrize("scene", ["stomach_flat", "colon", "colon_random"])
def test_same_seed_and_config_give_identical_files_flat(tmp_path, scene):
    """Flat light, and the colon (randomised too): every file is byte for byte equal too."""
    cfg = small_config(scene)
    render(tmp_path / "a", cfg=cfg)
    render(tmp_path / "b", cfg=cfg)
    assert_same_bytes(tmp_path / "a", tmp_path / "b")   # rgb/*.png and meta.json included


def test_renderer_build_is_deterministic():
    """Build the renderer the way generate_sequence does, several times, at the default scene's
    mesh resolution: normals and images must not change (Mitsuba's own parallel normal
    recomputation differed in the last bits almost every time at this size)."""
    import os

    import mitsuba as mi

    from sim import render as sim_render
    if sim_render.variant().startswith("scalar") or (os.cpu_count() or 1) < 2:
        pytest.skip("the race needs a parallel (llvm/cuda) variant and >= 2 cores")
    from sim.anatomy import make_stomach
    from sim.trajectory import make_trajectory

    cfg = config.replace(small_config(width=32, height=24, spp=4), "anatomy",
                         rings=config.load().anatomy.rings, segments=config.load().anatomy.segments)
    rng = np.random.default_rng(SEED)
    stomach = make_stomach(cfg.anatomy, rng)
    poses = make_trajectory(cfg.trajectory, stomach, 2, rng).poses
    albedo = np.full((16, 16, 3), 0.5, dtype=np.float32)
    K = camera.intrinsics(32, 24, cfg.camera.fov_deg)
    normals, images = [], []
    for _ in range(4):
        r = sim_render.Renderer(sim_render.MeshData(stomach.vertices, stomach.faces, stomach.uv),
                                albedo, K, 32, 24, cfg.light, cfg.render)
        normals.append(np.array(mi.traverse(r.scene)["wall.vertex_normals"]))
        r.set_pose(poses[0])
        images.append(r.rgb(seed=1))
    for n, im in zip(normals[1:], images[1:]):
        assert np.array_equal(n, normals[0])
        assert np.array_equal(im, images[0])


def test_different_seed_gives_different_sequence(reference, tmp_path):
    other = tmp_path / "other"
    render(other, seed=SEED + 1)
    a, b = fmt.read_sequence(reference), fmt.read_sequence(other)
    assert not np.allclose(a.poses, b.poses)
    assert not np.array_equal(a.depth(0), b.depth(0))
    assert (reference / "mesh.ply").read_bytes() != (other / "mesh.ply").read_bytes()
    assert fmt.read_meta(other)["source"]["seed"] == SEED + 1


# --------------------------------------------------------------------------------------------
# Interruption and resume


def interrupt_render(out: Path, monkeypatch, cfg, on_call: int) -> int:
    """Render into out, interrupted (KeyboardInterrupt) in the middle of writing image number
    `on_call`: its temp file exists and holds half a PNG when the exception comes. Returns how
    many images were written before."""
    real_write_rgb = fmt.write_rgb
    calls = []

    def interrupted_write_rgb(seq, i, rgb):
        calls.append(i)
        if len(calls) == on_call:
            def half_save(path, pixels):
                Path(path).write_bytes(b"\x89PNG\r\n\x1a\n half")
                raise KeyboardInterrupt
            monkeypatch.setattr(fmt, "_write_png", half_save)
        return real_write_rgb(seq, i, rgb)

    monkeypatch.setattr(fmt, "write_rgb", interrupted_write_rgb)
    with pytest.raises(KeyboardInterrupt):
        render(out, cfg=cfg)
    monkeypatch.undo()
    assert len(calls) == on_call
    return on_call - 1


@pytest.mark.parametrize("scene", ["stomach", "stomach_flat", "stomach_random"])
def test_resume_after_interruption(reference, tmp_path, monkeypatch, scene):
    cfg = small_config(scene)
    if scene == "stomach":
        full = reference
    else:
        full = tmp_path / "full"
        render(full, cfg=cfg)
    out = tmp_path / "resumed"
    written = interrupt_render(out, monkeypatch, cfg, on_call=3)
    assert written == 2

    assert fmt.is_incomplete(out)
    assert (out / fmt.INCOMPLETE_MARKER).is_file()
    with pytest.raises(FormatError, match="incomplete"):
        validate(out)
    with pytest.raises(FormatError, match="incomplete"):
        fmt.read_sequence(out)
    assert hidden_litter(out) == []
    assert sorted(p.name for p in (out / "rgb").iterdir()) == ["000000.png", "000001.png"]
    assert not (out / "meta.json").exists()

    report = render(out, cfg=cfg)
    assert report.frames == N
    assert report.rendered == N - written
    assert not fmt.is_incomplete(out)
    validate(out)
    assert_same_bytes(full, out)


@pytest.mark.parametrize("record", ["kept", "lost"])
def test_resume_knows_the_exposures_of_frames_it_does_not_render(reference, tmp_path, monkeypatch, record):
    """Each frame is metered on its own render; an interrupted render keeps the metering of
    the frames it wrote in format.EXPOSURES_PROGRESS_FILE (the auto-exposure loop's state at the
    next frame needs them), so the resumed meta.json (and every frame) is the uninterrupted
    one's. Without the record (killed between it and a frame), the frames on disk are metered
    again on a re-render, to the same values (tests/test_auto_exposure.py: the record holds
    the metered values, not the applied)."""
    out = tmp_path / "resumed"
    written = interrupt_render(out, monkeypatch, small_config(), on_call=3)
    progress = out / fmt.EXPOSURES_PROGRESS_FILE
    recorded = {int(k): v for k, v in json.loads(progress.read_text()).items()}
    assert written == 2 and set(recorded) >= {0, 1}        # every frame on disk has its metering
    assert recorded[0] == fmt.read_meta(reference)["exposures"][0]     # the loop starts at m_0
    if record == "lost":
        progress.unlink()
    render(out)
    assert not progress.exists()
    assert_same_bytes(reference, out)


def test_resume_rerenders_frame_with_only_depth(tmp_path, monkeypatch):
    """Interrupted between a frame's depth and its image: that frame is rendered again."""
    cfg = small_config("stomach_flat")
    full, out = tmp_path / "full", tmp_path / "half"
    render(full, cfg=cfg)
    assert interrupt_render(out, monkeypatch, cfg, on_call=1) == 0
    assert (out / "depth" / "000000.npy").exists() and not (out / "rgb" / "000000.png").exists()
    assert render(out, cfg=cfg).rendered == N
    assert_same_bytes(full, out)


def test_rerun_on_complete_folder_touches_nothing(reference):
    before = {p: p.stat().st_mtime_ns for p in reference.rglob("*")}
    contents = {p: p.read_bytes() for p in reference.rglob("*") if p.is_file()}
    report = render(reference)
    assert report.rendered == 0
    assert report.frames == N
    assert {p: p.stat().st_mtime_ns for p in reference.rglob("*")} == before
    assert {p: p.read_bytes() for p in reference.rglob("*") if p.is_file()} == contents


# --------------------------------------------------------------------------------------------
# Refusals


@pytest.mark.parametrize("change", ["seed", "spp", "frames"])
def test_folder_with_other_config_is_refused_then_overwritten(tmp_path, change):
    out = tmp_path / "seq"
    render(out, frames=3)
    kw = {"seed": SEED, "frames": 3, "cfg": small_config()}
    if change == "seed":
        kw["seed"] = SEED + 1
    elif change == "spp":
        kw["cfg"] = small_config(spp=1)
    else:
        kw["frames"] = 2
    before = {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    with pytest.raises(EndosimError, match="--overwrite") as e:
        render(out, **kw)
    assert change in str(e.value)       # the message says what differs
    assert {p.name: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before

    report = render(out, overwrite=True, **kw)
    assert report.rendered == kw["frames"]
    summary = validate(out)
    assert summary["frames"] == kw["frames"]
    meta = fmt.read_meta(out)
    assert meta["source"]["seed"] == kw["seed"]
    assert meta["source"]["config"] == config.to_dict(kw["cfg"])


def test_interrupted_folder_with_other_config_is_refused(tmp_path, monkeypatch):
    out = tmp_path / "seq"

    def boom(seq, i, rgb):
        raise KeyboardInterrupt

    monkeypatch.setattr(fmt, "write_rgb", boom)
    with pytest.raises(KeyboardInterrupt):
        render(out, frames=3)
    monkeypatch.undo()
    with pytest.raises(EndosimError, match="--overwrite"):
        render(out, frames=3, seed=SEED + 1)
    assert render(out, frames=3, seed=SEED + 1, overwrite=True).rendered == 3
    validate(out)


def test_overwrite_replaces_sequence_with_damaged_meta(tmp_path):
    out = tmp_path / "seq"
    render(out, frames=2)
    (out / "meta.json").write_text("{not json")
    with pytest.raises(EndosimError):          # without overwrite: refused, fine
        render(out, frames=2)
    assert render(out, frames=2, overwrite=True).rendered == 2
    validate(out)


def test_non_sequence_folder_is_refused(tmp_path):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    for overwrite in (False, True):      # not even --overwrite deletes someone else's folder
        with pytest.raises(EndosimError, match="not empty"):
            render(out, frames=2, overwrite=overwrite)
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


def test_output_that_is_a_file_is_refused(tmp_path):
    out = tmp_path / "afile"
    out.write_text("x")
    with pytest.raises(EndosimError, match="not a folder"):
        render(out, frames=2)
    assert out.read_text() == "x"


def test_empty_existing_folder_is_used(tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    assert render(out, frames=2).rendered == 2
    validate(out)


@pytest.mark.parametrize("frames", [0, -1])
def test_frames_must_be_positive(tmp_path, frames):
    out = tmp_path / "none"
    with pytest.raises(EndosimError, match="at least 1"):
        render(out, frames=frames)
    assert not out.exists()


# --------------------------------------------------------------------------------------------
# srgb_encode


def test_srgb_encode_hand_values():
    def expected(x):   # IEC 61966-2-1, written out here independently
        v = 12.92 * x if x <= 0.0031308 else 1.055 * x ** (1 / 2.4) - 0.055
        return int(round(v * 255))

    x = np.array([0.0, 1.0, 0.5, 0.002, 0.0031308, 0.2, 0.9], dtype=np.float64)
    out = srgb_encode(x)
    assert out.dtype == np.uint8
    assert out[0] == 0 and out[1] == 255
    assert expected(0.5) == 188 and out[2] == 188
    assert out[3] == round(12.92 * 0.002 * 255) == 7
    assert out.tolist() == [expected(float(v)) for v in x]


def test_srgb_encode_clips():
    out = srgb_encode(np.array([-0.5, -1e-6, 1.0 + 1e-6, 3.0, 1e9], dtype=np.float32))
    assert out.tolist() == [0, 0, 255, 255, 255]


def test_srgb_encode_keeps_shape_and_is_monotonic():
    x = np.linspace(0, 1, 200001, dtype=np.float64).reshape(1, -1, 1).repeat(3, axis=2)
    out = srgb_encode(x)
    assert out.shape == x.shape
    assert (np.diff(out[0, :, 0].astype(int)) >= 0).all()
    assert set(np.unique(out)) == set(range(256))    # every code value is reachable


# --------------------------------------------------------------------------------------------
# subject_plan


def test_subject_plan_all():
    assert subject_plan(6, 0, None) == [(f"subject_{k}", k) for k in range(1, 7)]
    assert subject_plan(3, 10, None) == [("subject_1", 11), ("subject_2", 12), ("subject_3", 13)]


def test_subject_plan_shard():
    assert subject_plan(6, 0, (0, 2)) == [("subject_1", 1), ("subject_3", 3), ("subject_5", 5)]
    assert subject_plan(6, 0, (1, 2)) == [("subject_2", 2), ("subject_4", 4), ("subject_6", 6)]


@pytest.mark.parametrize("n", [1, 2, 3, 4])
@pytest.mark.parametrize("subjects", [1, 5, 6])
def test_shards_cover_every_subject_once(n, subjects):
    shards = [subject_plan(subjects, 0, (i, n)) for i in range(n)]
    together = [entry for shard in shards for entry in shard]
    assert sorted(together) == sorted(subject_plan(subjects, 0, None))
    assert len(together) == len(set(together)) == subjects


def test_blur_samples_split_the_spp_into_counts_the_sampler_takes():
    from sim.generate import blur_samples
    blur = {"motion_blur": 0.5, "blur_subframes": 3}
    assert blur_samples(16, {}, 10, "multijitter") == (1, 16)          # no blur: the scene's spp
    assert blur_samples(16, blur, 10, "independent") == (3, 5)
    assert blur_samples(16, blur, 10, "multijitter") == (3, 6)         # 5 is not a multijitter count
    assert blur_samples(16, blur, 1, "multijitter") == (1, 16)         # one frame cannot blur
