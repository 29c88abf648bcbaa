"""Shared fixtures: small scene configs and short rendered sequences (rendered once per run)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from endosim import config


def load_benchmark(name: str):
    """benchmarks/<name>.py as a module (the folder is not a package)."""
    spec = importlib.util.spec_from_file_location(
        name, Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def small_config(scene: str = "stomach", width: int = 64, height: int = 56, spp: int = 2):
    """The scene with a coarse mesh and texture and a tiny image: seconds to render. (A colon
    keeps rings for its 1.1 m: at 160 it would have no haustral folds left to see.)"""
    cfg = config.load(scene)
    long = cfg.anatomy.kind == "colon"
    cfg = config.replace(cfg, "anatomy", rings=480 if long else 160, segments=72)
    cfg = config.replace(cfg, "texture", width=256, height=128)
    cfg = config.replace(cfg, "camera", width=width, height=height)
    return config.replace(cfg, "render", spp=spp)


@pytest.fixture(scope="session")
def smoke_checkpoint(tmp_path_factory):
    """``smoke_checkpoint(method, sequence, **overrides)`` -> the last.pt of a smoke run of the
    method on that one sequence (train.config.make_config's overrides, e.g. stride=2). Each
    (method, sequence, overrides) is trained once per test session; tests read the checkpoint
    and write elsewhere."""
    from train.config import make_config
    from train.trainer import train
    made = {}

    def make(method: str, sequence, **overrides) -> Path:
        key = (method, str(sequence), tuple(sorted(overrides.items())))
        if key not in made:
            run = tmp_path_factory.mktemp(f"smoke_{method}")
            train(make_config(method, [str(sequence)], "smoke", **overrides), run, progress=False)
            made[key] = run / "last.pt"
        return made[key]
    return make


@pytest.fixture(scope="session")
def flat_sequence(tmp_path_factory):
    """16 frames of stomach_flat at 288 x 256 with the scene's own mesh and texture."""
    from sim.generate import generate_sequence
    out = tmp_path_factory.mktemp("flat") / "seq"
    generate_sequence(config.load("stomach_flat"), 3, out, 16, progress=False)
    return out


@pytest.fixture(scope="session")
def colon_flat_sequence(tmp_path_factory):
    """12 frames of colon_flat at 128 x 112, coarse mesh and texture (small_config), seed 8: a
    slow withdrawal (0.18 mm a frame), so depth tests compare frames several apart."""
    from sim.generate import generate_sequence
    out = tmp_path_factory.mktemp("colon_flat") / "seq"
    generate_sequence(small_config("colon_flat", 128, 112, spp=2), 8, out, 12, progress=False)
    return out


@pytest.fixture(scope="session")
def spot_sequence(tmp_path_factory):
    """8 frames of the default spotlight scene at 288 x 256 (same subject seed as flat)."""
    from sim.generate import generate_sequence
    out = tmp_path_factory.mktemp("spot") / "seq"
    generate_sequence(config.load("stomach"), 3, out, 8, progress=False)
    return out


@pytest.fixture(scope="session")
def render40(tmp_path_factory):
    """40 default frames at 144 x 128, seed 2, full mesh and texture (SIFT and stereo need the
    texture): the input of the `endosim sfm` tests (tests/test_sfm.py, tests/test_mvs.py)."""
    from sim.generate import generate_sequence
    cfg = config.replace(config.load("stomach"), "camera", width=144, height=128)
    out = tmp_path_factory.mktemp("render40") / "seq"
    generate_sequence(cfg, 2, out, 40, progress=False)
    return out


@pytest.fixture(scope="session")
def tiny_seq(tmp_path_factory):
    """10 flat-lit frames at 64 x 64: 8 triplets, seconds to train on."""
    from smoke_training import tiny_sequence
    return tiny_sequence(tmp_path_factory.mktemp("tiny") / "seq")


@pytest.fixture(scope="session")
def light_sequences(tmp_path_factory):
    """The light gate's scene (tests/light_scene.py), spotlit and flat-lit: same stomach, path
    and texture, 13 frames at 128 x 96. Returns (spot folder, flat folder)."""
    from light_scene import render_light_scene
    root = tmp_path_factory.mktemp("light")
    return (render_light_scene(root / "spot", "spot", frames=13),
            render_light_scene(root / "flat", "flat", frames=13))


FISHEYE_CAMERA = {"model": "opencv_fisheye", "fov_deg": 160.0, "fov_axis": "x",
                  "lens_params": [0.02, -0.004, 0.0, 0.0]}


@pytest.fixture(scope="session")
def fisheye_flat_sequence(tmp_path_factory):
    """16 frames of stomach_flat at 144 x 128 through a fisheye of 160 degrees across the width
    (the corners look behind the image plane); range depth. Its centre resolves ~2.4x fewer
    pixels per degree than flat_sequence's pinhole, so the texture's features are 2.4x larger
    (the loss-at-GT bounds are the pinhole's), opaque (no subsurface blur, which is in mm and
    would not scale with them), and the mesh is halved in each direction."""
    from sim.generate import generate_sequence
    cfg = config.replace(config.load("stomach_flat"), "camera", width=144, height=128, **FISHEYE_CAMERA)
    cfg = config.replace(cfg, "texture", feature_scale=2.4, width=1024, height=512, scatter_mm=(0.0, 0.0, 0.0))
    cfg = config.replace(cfg, "anatomy", rings=300, segments=120)
    cfg = config.replace(cfg, "render", spp=16)      # as scenes/stomach_fisheye.toml: 4 spp aliases
    out = tmp_path_factory.mktemp("fisheye_flat") / "seq"
    generate_sequence(cfg, 3, out, 16, progress=False)
    return out


@pytest.fixture(scope="session")
def tiny_fisheye(tmp_path_factory):
    """10 flat-lit frames at 64 x 64 through the 160-degree fisheye. Seed 1 moves ~0.9 mm per
    frame: at 2.5 degrees per pixel a slower path barely moves the image, and the automask
    then keeps almost no pixel to learn from. Opaque: at that resolution the subsurface blur
    leaves too little texture for 12 steps to learn from."""
    from sim.generate import generate_sequence
    cfg = config.replace(small_config("stomach_flat", 64, 64, spp=2), "camera", **FISHEYE_CAMERA)
    cfg = config.replace(cfg, "texture", scatter_mm=(0.0, 0.0, 0.0))
    out = tmp_path_factory.mktemp("tiny_fisheye") / "seq"
    generate_sequence(cfg, 1, out, 10, progress=False)
    return out
