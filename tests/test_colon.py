"""The procedural colon (sim/colon.py): a closed, valid tube that never folds over or touches
itself, of a colon's size, with a narrower sigmoid, haustral folds between three taeniae, and a
withdrawal path; plus the anatomy-kind rules of the scene loader."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from endosim import EndosimError, config
from sim.colon import make_colon
from sim.lumen import make_lumen
from sim.trajectory import make_trajectory

SEEDS = range(6)


def coarse(**changes):
    return config.replace(config.load("colon"), "anatomy", rings=480, segments=72, **changes)


@pytest.fixture(scope="module")
def default_colon():
    """The preset's full mesh, seed 1."""
    cfg = config.load("colon")
    return cfg, make_colon(cfg.anatomy, np.random.default_rng(1))


@pytest.fixture(scope="module")
def coarse_colons():
    cfg = coarse()
    return cfg, [make_colon(cfg.anatomy, np.random.default_rng(seed)) for seed in SEEDS]


def ring_grid(lumen, segments):
    """Ring vertices as (rings, segments + 1, 3) (the last column is the seam copy)."""
    return lumen.vertices[:-2].reshape(-1, segments + 1, 3)


def check_valid_surface(lumen, segments):
    """Closed, facing the lumen, no ring folding back at a flexure, no part of the wall reaching
    into a distant part of the tube."""
    mesh = trimesh.Trimesh(lumen.vertices, lumen.faces, process=False)
    mesh.merge_vertices()
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume < 0                                   # normals face the lumen
    v, f = lumen.vertices, lumen.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    ring = np.minimum(f[:, 1] // (segments + 1), len(lumen.centres) - 1)
    assert ((n * (lumen.centres[ring] - v[f].mean(axis=1))).sum(axis=1) > 0).all()   # none inside out
    grid = ring_grid(lumen, segments)
    step = np.einsum("rsk,rk->rs", grid[1:] - grid[:-1], lumen.tangent[:-1])
    assert (step > 0).all()                                  # consecutive rings advance everywhere
    # every wall vertex is nearer its own ring's centre than any centre far along the tube
    # (so two loops of the tube never overlap), checked with a k-d tree of the centres
    from scipy.spatial import cKDTree
    wall = grid[:, :-1].reshape(-1, 3)
    own = np.repeat(np.arange(len(grid)), segments)
    d_own = np.linalg.norm(wall - lumen.centres[own], axis=1)
    reach = 3 * d_own.max()
    tree = cKDTree(lumen.centres)
    near = tree.query_ball_point(wall, d_own + 1e-9)
    for k, idx in enumerate(near):
        far = np.abs(lumen.arc[idx] - lumen.arc[own[k]]) > reach
        assert not far.any(), f"vertex {k} reaches into the tube {lumen.arc[np.array(idx)[far]]} mm along"


def test_the_preset_colon_is_a_valid_surface(default_colon):
    cfg, lumen = default_colon
    check_valid_surface(lumen, cfg.anatomy.segments)


def test_every_tested_seed_gives_a_valid_surface(coarse_colons):
    cfg, colons = coarse_colons
    for lumen in colons:
        check_valid_surface(lumen, cfg.anatomy.segments)


def test_size_and_the_narrower_sigmoid(coarse_colons):
    cfg, colons = coarse_colons
    for lumen in colons:
        length = lumen.body[1] - lumen.body[0]
        assert 900 < length < 1400                           # mm, rectum to caecum
        grid = ring_grid(lumen, cfg.anatomy.segments)[:, :-1]
        radius = np.linalg.norm(grid - lumen.centres[:, None], axis=2).mean(axis=1)
        frac = (lumen.arc - lumen.body[0]) / length
        sigmoid = np.median(radius[(frac > 0.14) & (frac < 0.3)])
        proximal = np.median(radius[(frac > 0.6) & (frac < 0.9)])
        assert 15 < sigmoid < proximal - 4 and proximal < 35


def test_folds_lie_between_three_taeniae(default_colon):
    """The folds (the wall's fine structure along the colon: radius minus its 30 mm running
    mean) vanish at three angles 120 degrees apart, the taeniae: over any 100 mm of the colon
    their strength around the circumference has the third harmonic as its strongest; and
    midway between taeniae the wall dips in a fold every haustra_spacing_mm or so."""
    cfg, lumen = default_colon
    a = cfg.anatomy
    grid = ring_grid(lumen, a.segments)[:, :-1]
    radius = np.linalg.norm(grid - lumen.centres[:, None], axis=2)
    length = lumen.body[1] - lumen.body[0]
    frac = (lumen.arc - lumen.body[0]) / length
    step = np.median(np.diff(lumen.arc))
    k = int(round(30 / step))
    mean = np.stack([np.convolve(np.pad(c, k, mode="edge"), np.ones(2 * k + 1) / (2 * k + 1), "valid")
                     for c in radius.T], axis=1)
    fine = radius - mean
    harmonics = []
    for start in np.arange(0.15, 0.9, 100 / length):
        window = (frac > start) & (frac < start + 100 / length)
        strength = fine[window].std(axis=0)
        harmonics.append(np.abs(np.fft.rfft(strength - strength.mean()))[1:7])
    harmonics = np.array(harmonics)
    assert (harmonics.argmax(axis=1) == 2).mean() > 0.9, harmonics.argmax(axis=1)
    # folds crossed by the column of strongest fine structure, against the expected count
    body = (frac > 0.4) & (frac < 0.9)
    column = fine[body].std(axis=0).argmax()
    dip = fine[body, column] < -0.1 * np.median(radius[body])
    folds = int((dip[1:] & ~dip[:-1]).sum())
    expected = 0.5 * length / np.mean(a.haustra_spacing_mm)
    assert 0.6 * expected < folds < 1.4 * expected, (folds, expected)
    # and there are none in the rectum (away from the anal dome, which the running mean sees)
    rectum = (lumen.arc > lumen.body[0] + 40) & (frac < 0.075)
    assert fine[rectum].min() > -0.05 * np.median(radius[rectum])   # no fold dips into the lumen


def test_same_seed_same_colon_other_seed_other_colon(coarse_colons):
    cfg, colons = coarse_colons
    again = make_colon(cfg.anatomy, np.random.default_rng(SEEDS[1]))
    np.testing.assert_array_equal(again.vertices, colons[1].vertices)
    assert np.abs(colons[0].vertices - colons[1].vertices).mean() > 3.0


def test_a_layout_that_touches_itself_is_a_clear_error():
    folded = ((0.0, 0.0, 0.0), (200.0, 0.0, 0.0), (200.0, 30.0, 0.0), (0.0, 30.0, 0.0))
    with pytest.raises(EndosimError, match="touched itself"):
        make_colon(coarse(layout_mm=folded, jitter_mm=0.0).anatomy, np.random.default_rng(0))


def test_the_path_is_a_withdrawal_looking_deeper(coarse_colons):
    """Clips move towards the anus on balance (decreasing arc), with the camera looking
    towards the caecum (+tangent), i.e. against its own motion."""
    cfg, colons = coarse_colons
    net, against = [], []
    for seed, lumen in zip(SEEDS, colons):
        poses = make_trajectory(cfg.trajectory, lumen, 300, np.random.default_rng(100 + seed)).poses
        x = poses[:, :3, 3]
        nearest = [int(np.argmin(np.linalg.norm(lumen.centres - p, axis=1))) for p in x[[0, -1]]]
        net.append(lumen.arc[nearest[1]] - lumen.arc[nearest[0]])
        motion = np.diff(x, axis=0)
        against.append((motion * poses[1:, :3, 2]).sum())
    # Measured over path seeds 100 + seed + 1000 k, k = 0-9: 5 or 6 of the 6 paths withdraw and
    # look against their motion (56 and 57 of 60); k = 0 gives 5 of 6, so the former bar of 5
    # was met exactly. A reversed withdrawal or a camera looking along its motion gives ~0.
    assert sum(d < 0 for d in net) >= len(net) - 2, net
    assert sum(a < 0 for a in against) >= len(against) - 2, against


def test_make_lumen_dispatches_on_the_kind(coarse_colons):
    cfg, colons = coarse_colons
    assert make_lumen(cfg.anatomy, np.random.default_rng(SEEDS[0])).vertices.tolist() == colons[0].vertices.tolist()
    st = make_lumen(config.replace(config.load("stomach"), "anatomy", rings=100, segments=40).anatomy,
                    np.random.default_rng(0))
    assert st.withdrawal is None and colons[0].withdrawal == -1.0


# --------------------------------------------------------------------------------------------
# The loader: kinds, their presets and schemas


def write(path, text):
    path.write_text(text)
    return path


def test_presets_have_their_kind():
    assert config.load("colon").anatomy.kind == "colon"
    assert config.load("colon_flat").light.mode == "flat"
    assert config.load("colon_random").randomize.fov_deg
    assert config.load("stomach").anatomy.kind == "stomach"


def test_colon_flat_differs_from_colon_only_in_light_mode_and_its_dry_wall():
    spot, flat = config.to_dict(config.load("colon")), config.to_dict(config.load("colon_flat"))
    assert spot.pop("name") == "colon" and flat.pop("name") == "colon_flat"
    assert spot["light"].pop("mode") == "spot" and flat["light"].pop("mode") == "flat"
    # the colon's wall is wet like the stomach's; flat light ignores it, so it draws none
    assert spot["randomize"].pop("specular") and spot["randomize"].pop("roughness")
    assert flat["randomize"].pop("specular") == [] and flat["randomize"].pop("roughness") == []
    assert spot == flat


def test_a_scene_of_a_kind_goes_on_its_kinds_preset(tmp_path):
    cfg = config.load(write(tmp_path / "c.toml", '[anatomy]\nkind = "colon"\nrings = 300\n'))
    assert cfg.anatomy.rings == 300
    assert cfg.anatomy.layout_mm == config.load("colon").anatomy.layout_mm
    assert cfg.texture == config.load("colon").texture                 # not the stomach's


def test_kind_is_recorded_and_read_back():
    d = config.to_dict(config.load("colon"))
    assert d["anatomy"]["kind"] == "colon"
    assert config.from_dict(d) == config.load("colon")
    assert "kind" not in config.to_dict(config.load("stomach"))["anatomy"]   # as before kinds


@pytest.mark.parametrize("text, match", [
    ('[anatomy]\nkind = "liver"\n', "unknown anatomy.kind 'liver'; valid kinds: stomach, colon"),
    ('base = "stomach_flat"\n[anatomy]\nkind = "colon"\n', "kind = 'colon' but its base is a stomach"),
    ('[anatomy]\nkind = "colon"\nrugae_count = 3\n', "unknown key.*anatomy.rugae_count"),
    ('[anatomy]\nkind = "colon"\nfold_height = [0.3, 0.9]\n', "fold_height"),
    ('[anatomy]\nkind = "colon"\nlayout_mm = [[0, 0, 0], [0, 0, 0], [9, 0, 0]]\n', "two equal consecutive"),
    ('[anatomy]\nkind = "colon"\nlayout_mm = [[0, 0], [9, 0]]\n',
     r"layout_mm must be tuple\[tuple\[float, float, float\]"),
])
def test_kind_errors_are_clear(tmp_path, text, match):
    with pytest.raises(config.ConfigError, match=match):
        config.load(write(tmp_path / "bad.toml", text))


def test_kind_is_not_a_key_to_replace():
    with pytest.raises(config.ConfigError, match="anatomy.kind"):
        config.replace(config.load("colon"), "anatomy", kind="stomach")


def test_a_withdrawal_stays_in_the_span_and_is_smooth():
    from sim.trajectory import ACCEL_MM, _stroke_arc
    cfg = config.load("colon").trajectory
    net = []
    for seed in range(30):
        arc, drawn = _stroke_arc(cfg, np.random.default_rng(seed), 400, 100.0, 900.0, withdrawal=-1.0)
        assert 100.0 - 1e-9 <= arc.min() and arc.max() <= 900.0 + 1e-9
        assert np.abs(np.diff(arc, 2)).max() <= ACCEL_MM + 1e-9
        assert drawn["start_direction"] == "withdraw"
        net.append(arc[-1] - arc[0])
    assert np.mean(np.array(net) < 0) > 0.8, net          # measured 0.93 (28 of 30)


@pytest.mark.parametrize("kind", ['"liver"', "[]", "3"])
def test_an_unknown_or_non_string_kind_is_one_config_error(tmp_path, kind):
    with pytest.raises(config.ConfigError, match="unknown anatomy.kind"):
        config.load(write(tmp_path / "k.toml", f"[anatomy]\nkind = {kind}\n"))
