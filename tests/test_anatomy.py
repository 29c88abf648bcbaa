"""The procedural stomach: closed, facing the lumen, of realistic size, different per seed."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from endosim import config
from sim.anatomy import make_stomach
from sim.texture import line_halfwidth, make_albedo, smooth_noise, subsurface_blur


@pytest.fixture(scope="module")
def default_stomach():
    return make_stomach(config.load("stomach").anatomy, np.random.default_rng(1))


def ring_grid(stomach, segments):
    """Ring vertices as (rings, segments + 1, 3) (the last column is the seam copy)."""
    return stomach.vertices[:-2].reshape(-1, segments + 1, 3)


def test_mesh_is_closed_and_its_normals_face_the_lumen(default_stomach):
    st = default_stomach
    mesh = trimesh.Trimesh(st.vertices, st.faces, process=False)
    mesh.merge_vertices()          # the texture seam duplicates positions; merged it must close
    assert mesh.is_watertight
    assert mesh.volume < 0         # inward normals: trimesh's signed volume is negative
    # every face looks at the centreline point of its ring (none is inside out)
    v, f = st.vertices, st.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    segments = config.load("stomach").anatomy.segments
    ring = np.minimum(f[:, 1] // (segments + 1), len(st.centres) - 1)
    to_axis = st.centres[ring] - v[f].mean(axis=1)
    assert ((n * to_axis).sum(axis=1) > 0).all()


def test_rings_never_fold_back_along_the_centreline(default_stomach):
    """Consecutive rings advance along the local tangent on every side (no self-overlap at the
    bend, where the inner wall would otherwise cross itself)."""
    st = default_stomach
    grid = ring_grid(st, config.load("stomach").anatomy.segments)
    step = np.einsum("rsk,rk->rs", grid[1:] - grid[:-1], st.tangent[:-1])
    assert (step > 0).all()


def test_size_is_that_of_a_stomach(default_stomach):
    st = default_stomach
    cfg = config.load("stomach").anatomy
    grid = ring_grid(st, cfg.segments)
    greater = np.linalg.norm(np.diff(grid[:, 0], axis=0), axis=1).sum()   # phi = 0 column
    lesser = np.linalg.norm(np.diff(grid[:, cfg.segments // 2], axis=0), axis=1).sum()
    assert 220 < greater < 420 and lesser < greater
    radius = np.linalg.norm(grid[:, :-1] - st.centres[:, None], axis=2)
    body = slice(len(radius) // 10, -len(radius) // 10)
    assert 10 < np.median(radius[body]) < 50              # lumen tens of mm across
    assert 400 < -trimesh.Trimesh(st.vertices, st.faces).volume / 1000 < 2000   # ml


def test_sizes_are_parameters():
    small = config.replace(config.load("stomach"), "anatomy", rings=100, segments=40).anatomy
    st = make_stomach(small, np.random.default_rng(0))
    assert len(st.vertices) == 100 * 41 + 2               # rings x (segments + seam) + 2 poles
    assert len(st.faces) == 2 * 99 * 40 + 2 * 40


def test_same_seed_same_stomach_other_seed_other_stomach():
    cfg = config.replace(config.load("stomach"), "anatomy", rings=120, segments=48).anatomy
    a = make_stomach(cfg, np.random.default_rng(5))
    b = make_stomach(cfg, np.random.default_rng(5))
    c = make_stomach(cfg, np.random.default_rng(6))
    np.testing.assert_array_equal(a.vertices, b.vertices)
    assert np.abs(a.vertices - c.vertices).mean() > 1.0      # mm: visibly another subject


def test_rugae_run_along_the_body(default_stomach):
    """Folds are ridges around the circumference that persist along the centreline: the wall
    radius of a body ring varies by millimetres around it, and that pattern is still there
    (correlated) on the ring 10 mm further along."""
    st = default_stomach
    cfg = config.load("stomach").anatomy
    grid = ring_grid(st, cfg.segments)[:, :-1]
    radius = np.linalg.norm(grid - st.centres[:, None], axis=2)
    i = int(np.searchsorted(st.arc, st.body[0] + 0.4 * (st.body[1] - st.body[0])))
    j = int(np.searchsorted(st.arc, st.arc[i] + 10.0))
    a, b = radius[i] - radius[i].mean(), radius[j] - radius[j].mean()
    assert a.std() > 1.0
    assert np.corrcoef(a, b)[0, 1] > 0.6


def test_uv_in_range_and_seam_shares_positions(default_stomach):
    st = default_stomach
    segments = config.load("stomach").anatomy.segments
    assert st.uv.min() >= 0 and st.uv.max() <= 1
    grid = ring_grid(st, segments)
    np.testing.assert_array_equal(grid[:, 0], grid[:, -1])
    uv = st.uv[:-2].reshape(grid.shape[0], segments + 1, 2)
    assert (uv[:, 0, 1] == 0).all() and (uv[:, -1, 1] == 1).all()


def test_smooth_noise_is_normalised_and_periodic():
    field = smooth_noise(np.random.default_rng(0), (128, 256), (10.0, 10.0))
    assert abs(field.mean()) < 1e-5 and field.std() == pytest.approx(1.0, abs=1e-4)
    # periodic: the jump across the wrap is like any neighbour step, not larger
    inner = np.abs(np.diff(field, axis=0)).mean()
    wrap = np.abs(field[0] - field[-1]).mean()
    assert wrap < 1.5 * inner


def test_albedo_is_reddish_mucosa_with_texture():
    cfg = config.replace(config.load("stomach"), "texture", width=512, height=256).texture
    a = make_albedo(cfg, np.random.default_rng(0), (0.3, 0.3))
    b = make_albedo(cfg, np.random.default_rng(1), (0.3, 0.3))
    assert a.shape == (256, 512, 3) and a.dtype == np.float32
    assert 0 < a.min() and a.max() < 1
    r, g, bl = a.reshape(-1, 3).mean(axis=0)
    assert r > 1.5 * g and g > bl * 0.9                      # red mucosa
    assert a[..., 0].std() > 0.03                             # enough texture to match
    assert np.abs(a - b).mean() > 0.01                        # seeds give other subjects


def test_subsurface_blur_is_a_gaussian_of_the_channels_scattering_length():
    # one bright texel on a grey periodic texture: each channel spreads into a Gaussian whose
    # std on the surface, in mm along rows and columns, is that channel's scatter_mm
    texel_mm = (0.25, 0.1)
    albedo = np.full((256, 512, 3), 0.2, np.float32)
    albedo[128, 256] = 0.9
    out = subsurface_blur(albedo, (1.5, 0.5, 0.0), texel_mm)
    np.testing.assert_array_equal(out[..., 2], albedo[..., 2])         # 0: untouched, bit for bit
    y = (np.arange(256) - 128)[:, None] * texel_mm[0]
    x = (np.arange(512) - 256)[None, :] * texel_mm[1]
    for c, sigma in ((0, 1.5), (1, 0.5)):
        spot = out[..., c].astype(np.float64) - float(albedo[0, 0, c])   # above the float32 grey
        assert spot.sum() == pytest.approx(0.7, rel=1e-4)                # energy kept
        assert np.sqrt((spot * y ** 2).sum() / spot.sum()) == pytest.approx(sigma, rel=0.01)
        assert np.sqrt((spot * x ** 2).sum() / spot.sum()) == pytest.approx(sigma, rel=0.01)


def test_vessel_line_width_rests_on_the_noise_fields_gradient():
    # line_halfwidth assumes |grad| of a unit-std smooth_noise field of feature size s is about
    # pi / s: measure it (the RMS gradient magnitude), so a change of the filter fails here
    s = 12.0
    field = smooth_noise(np.random.default_rng(3), (512, 512), (s, s)).astype(np.float64)
    gy, gx = np.gradient(field)
    assert np.sqrt((gy ** 2 + gx ** 2).mean()) == pytest.approx(np.pi / s, rel=0.05)
    assert line_halfwidth(0.8, s) == pytest.approx(0.8 * np.pi / (2 * s))


def test_translucent_albedo_keeps_fine_detail_in_green_more_than_in_red():
    cfg = config.replace(config.load("stomach"), "texture", width=512, height=256).texture
    assert cfg.scatter_mm[0] > cfg.scatter_mm[1] > 0          # the default mucosa is translucent
    sharp = make_albedo(dataclasses.replace(cfg, scatter_mm=(0.0, 0.0, 0.0)), np.random.default_rng(0), (0.2, 0.2))
    soft = make_albedo(cfg, np.random.default_rng(0), (0.2, 0.2))

    def detail(a):   # std of the texel-to-texel steps: the fine texture photometric losses use
        return np.abs(np.diff(a, axis=1)).mean(axis=(0, 1)) / a.mean(axis=(0, 1))

    d_sharp, d_soft = detail(sharp), detail(soft)
    assert (d_soft < 0.8 * d_sharp).all()                    # every channel softened ...
    assert d_soft[1] / d_sharp[1] > 1.5 * d_soft[0] / d_sharp[0]   # ... red the most
    np.testing.assert_allclose(soft.mean(axis=(0, 1)), sharp.mean(axis=(0, 1)), rtol=1e-3)   # same colour


def test_texture_config_refuses_bad_translucency():
    cfg = config.load("stomach")
    for bad in ({"scatter_mm": (1.0, 0.3)}, {"scatter_mm": (-0.1, 0.3, 0.2)}, {"vessel_width_mm": 0.0}):
        with pytest.raises(config.ConfigError, match="texture.(scatter_mm|vessel_width_mm)"):
            config.replace(cfg, "texture", **bad)
