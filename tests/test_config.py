"""Tests for endosim.config: TOML presets -> frozen dataclasses, with loud errors."""

from __future__ import annotations

import dataclasses
import json
import re
import tomllib
from pathlib import Path

import pytest

from endosim import EndosimError, config
from endosim.config import ConfigError


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


# --------------------------------------------------------------------------------------------
# Presets


def test_load_default_is_stomach():
    cfg = config.load()
    assert isinstance(cfg, config.SceneConfig)
    assert cfg.name == "stomach"
    assert cfg == config.load("stomach")
    # a few values straight from scenes/stomach.toml
    assert (cfg.camera.width, cfg.camera.height) == (288, 256)
    assert cfg.light.mode == "spot"
    assert (cfg.render.sampler, cfg.render.spp) == ("multijitter", 3)
    # lists in the TOML become tuples (hashable, frozen all the way down)
    assert isinstance(cfg.anatomy.radius_profile, tuple)
    assert all(isinstance(p, tuple) for p in cfg.anatomy.radius_profile)
    assert cfg.anatomy.radius_profile[0] == (0.0, 40.0)


def test_stomach_flat_differs_only_in_light_mode_and_its_dry_wall():
    spot = config.to_dict(config.load("stomach"))
    flat = config.to_dict(config.load("stomach_flat"))
    assert spot["name"] == "stomach" and flat["name"] == "stomach_flat"
    assert spot["light"]["mode"] == "spot" and flat["light"]["mode"] == "flat"
    # the default wall is wet (a drawn GGX layer); flat light ignores it, so it draws none
    assert spot["randomize"]["specular"] and spot["randomize"]["roughness"]
    assert flat["randomize"]["specular"] == [] and flat["randomize"]["roughness"] == []
    assert flat["render"]["specular"] == 0
    # everything else is the same: drop the fields that differ and compare the rest
    for d in (spot, flat):
        del d["name"]
        del d["light"]["mode"]
        del d["randomize"]["specular"], d["randomize"]["roughness"]
    assert spot == flat


def test_preset_names_lists_shipped_presets():
    names = config.preset_names()
    assert {"stomach", "stomach_flat", "stomach_random", "colon", "colon_flat", "colon_random"} <= set(names)
    assert names == sorted(names)


@pytest.mark.parametrize("scene", config.preset_names())
def test_every_shipped_preset_loads(scene):
    assert config.load(scene).name == scene


def test_stomach_random_only_turns_randomisation_on():
    """stomach_random is stomach plus ranges and more samples (motion blur splits them among
    its sub-frames): every other section is the same, and in stomach.toml every range is off ([])
    but the wet layer's (specular, roughness: wet mucosa by default)."""
    plain, rnd = config.load("stomach"), config.load("stomach_random")
    for sec in ("anatomy", "texture", "trajectory", "camera", "light"):
        assert getattr(plain, sec) == getattr(rnd, sec), sec
    assert rnd.render == dataclasses.replace(plain.render, spp=16)
    ranges = [f.name for f in dataclasses.fields(config.RandomizeConfig)
              if isinstance(getattr(plain.randomize, f.name), tuple)]
    assert len(ranges) == 17
    wet = ("specular", "roughness")
    assert all(getattr(plain.randomize, k) == () for k in ranges if k not in wet)
    assert all(len(getattr(plain.randomize, k)) == 2 for k in wet)
    assert all(len(getattr(rnd.randomize, k)) == 2 for k in ranges)


def test_configs_are_frozen():
    cfg = config.load()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.camera.width = 10  # type: ignore[misc]


# --------------------------------------------------------------------------------------------
# User scene files


def test_user_file_overrides_only_what_it_says(tmp_path):
    path = write(tmp_path / "mine.toml", "[camera]\nwidth = 100\n[render]\nspp = 3\n")
    cfg = config.load(path)
    base = config.load("stomach")
    assert cfg.name == "mine"
    assert cfg.camera.width == 100 and cfg.render.spp == 3
    assert cfg.camera.height == base.camera.height
    assert cfg == dataclasses.replace(
        base, name="mine",
        camera=dataclasses.replace(base.camera, width=100),
        render=dataclasses.replace(base.render, spp=3))


def test_load_accepts_str_path(tmp_path):
    path = write(tmp_path / "s.toml", "[camera]\nheight = 64\n")
    assert config.load(str(path)).camera.height == 64


def test_unknown_key_names_file_key_and_valid_keys(tmp_path):
    path = write(tmp_path / "typo.toml", "[camera]\nwidht = 3\n")
    with pytest.raises(ConfigError) as e:
        config.load(path)
    msg = str(e.value)
    assert str(path) in msg
    assert "camera.widht" in msg
    for valid in ("width", "height", "fov_deg"):
        assert valid in msg
    assert "\n" not in msg


def test_config_error_is_an_endosim_error():
    assert issubclass(ConfigError, EndosimError)


def test_unknown_section_lists_valid_sections(tmp_path):
    path = write(tmp_path / "sec.toml", "[camra]\nwidth = 3\n")
    with pytest.raises(ConfigError) as e:
        config.load(path)
    msg = str(e.value)
    assert str(path) in msg
    assert "camra" in msg
    for sec in ("anatomy", "texture", "trajectory", "camera", "light", "render"):
        assert sec in msg


def test_unknown_preset_lists_presets():
    with pytest.raises(ConfigError) as e:
        config.load("no_such_scene")
    msg = str(e.value)
    assert "no_such_scene" in msg
    assert "stomach" in msg and "stomach_flat" in msg


def test_missing_scene_file(tmp_path):
    path = tmp_path / "absent.toml"
    with pytest.raises(ConfigError, match="not found") as e:
        config.load(path)
    assert str(path) in str(e.value)


def test_invalid_toml_names_file(tmp_path):
    path = write(tmp_path / "broken.toml", "[camera\nwidth = = 3\n")
    with pytest.raises(ConfigError) as e:
        config.load(path)
    msg = str(e.value)
    assert str(path) in msg
    assert "TOML" in msg


def test_base_inheritance(tmp_path):
    path = write(tmp_path / "flat_small.toml", 'base = "stomach_flat"\n[camera]\nwidth = 100\n')
    cfg = config.load(path)
    flat = config.load("stomach_flat")
    assert cfg.light.mode == "flat"
    assert cfg.camera.width == 100
    assert cfg == dataclasses.replace(flat, name="flat_small",
                                      camera=dataclasses.replace(flat.camera, width=100))


def test_base_chain_of_files(tmp_path):
    """A file based on a file based on a preset: later files win, key by key."""
    mid = write(tmp_path / "mid.toml", 'base = "stomach_flat"\n[camera]\nwidth = 100\nheight = 90\n')
    top = write(tmp_path / "top.toml", f'base = "{mid}"\n[camera]\nheight = 80\n')
    cfg = config.load(top)
    assert (cfg.camera.width, cfg.camera.height) == (100, 80)
    assert cfg.light.mode == "flat"


def test_base_loop_on_itself(tmp_path):
    path = tmp_path / "loop.toml"
    write(path, f'base = "{path}"\n[camera]\nwidth = 100\n')
    with pytest.raises(ConfigError, match="loop"):
        config.load(path)


def test_base_loop_between_two_files(tmp_path):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    write(a, f'base = "{b}"\n')
    write(b, f'base = "{a}"\n')
    with pytest.raises(ConfigError, match="loop"):
        config.load(a)


def test_unknown_base_preset(tmp_path):
    path = write(tmp_path / "b.toml", 'base = "nope"\n')
    with pytest.raises(ConfigError) as e:
        config.load(path)
    assert "nope" in str(e.value) and "stomach" in str(e.value)


def test_relative_base_is_relative_to_the_scene_file(tmp_path, monkeypatch):
    sub = tmp_path / "scenes"
    sub.mkdir()
    write(sub / "b.toml", 'base = "stomach_flat"\n[camera]\nheight = 70\n')
    a = write(sub / "a.toml", 'base = "b.toml"\n[camera]\nwidth = 100\n')
    monkeypatch.chdir(tmp_path)     # not the scene folder
    cfg = config.load(a)
    assert (cfg.camera.width, cfg.camera.height, cfg.light.mode) == (100, 70, "flat")


def test_bad_value_in_file_names_file_and_key(tmp_path):
    path = write(tmp_path / "mode.toml", '[light]\nmode = "laser"\n')
    with pytest.raises(ConfigError) as e:
        config.load(path)
    msg = str(e.value)
    assert str(path) in msg and "light.mode" in msg and "spot" in msg and "flat" in msg


def test_wrong_type_is_a_config_error(tmp_path):
    path = write(tmp_path / "type.toml", '[camera]\nwidth = "288"\n')
    with pytest.raises(ConfigError, match="camera.width"):
        config.load(path)


def test_section_that_is_not_a_table_is_a_config_error(tmp_path):
    path = write(tmp_path / "scalar.toml", "camera = 3\n")
    with pytest.raises(ConfigError, match="camera"):
        config.load(path)


# --------------------------------------------------------------------------------------------
# from_dict / to_dict


@pytest.mark.parametrize("scene", ["stomach", "stomach_flat", "stomach_random", "colon", "colon_random"])
def test_to_dict_from_dict_round_trip(scene):
    cfg = config.load(scene)
    d = config.to_dict(cfg)
    assert config.from_dict(d) == cfg
    # and through JSON, the way meta.json stores it
    assert config.from_dict(json.loads(json.dumps(d))) == cfg


def test_to_dict_is_plain_json():
    d = config.to_dict(config.load())
    assert set(d) == {"name", "anatomy", "texture", "trajectory", "camera", "light", "render",
                      "randomize"}
    assert isinstance(d["anatomy"]["radius_profile"], list)
    assert isinstance(d["anatomy"]["radius_profile"][0], list)
    assert json.loads(json.dumps(d)) == d


@pytest.mark.parametrize("root", ["stomach", "colon"])
def test_to_dict_has_every_key_of_the_root_preset(root):
    """Each kind's root preset names every key (the colon's its kind too; the stomach, the
    default kind, names none, and to_dict writes none for it)."""
    with open(config.SCENES_DIR / f"{root}.toml", "rb") as f:
        raw = tomllib.load(f)
    d = config.to_dict(config.load(root))
    for sec, keys in raw.items():
        assert set(d[sec]) == set(keys), sec


def test_from_dict_missing_key():
    d = config.to_dict(config.load())
    del d["camera"]["fov_deg"]
    with pytest.raises(ConfigError, match="fov_deg"):
        config.from_dict(d, source="x.json")


def test_from_dict_unknown_key_and_source():
    d = config.to_dict(config.load())
    d["render"]["sppp"] = 3
    with pytest.raises(ConfigError) as e:
        config.from_dict(d, source="meta.json")
    assert "meta.json" in str(e.value) and "render.sppp" in str(e.value) and "spp" in str(e.value)


# --------------------------------------------------------------------------------------------
# replace


def test_replace_changes_one_section():
    cfg = config.load()
    new = config.replace(cfg, "render", spp=6)
    assert new.render.spp == 6
    assert cfg.render.spp == 3           # the original is untouched
    assert new.camera == cfg.camera and new.anatomy == cfg.anatomy


@pytest.mark.parametrize("section, changes, match", [
    ("render", {"spp": 0}, "spp"),
    ("camera", {"width": 4}, "camera size"),
    ("camera", {"fov_deg": 180.0}, "fov_deg"),
    ("light", {"mode": "laser"}, "light.mode"),
    ("light", {"beam_width_deg": 80.0}, "beam_width_deg"),
    ("anatomy", {"rings": 3}, "rings"),
    ("trajectory", {"span": (0.5, 0.2)}, "span"),
    ("trajectory", {"offset": 1.0}, "offset"),
])
def test_replace_validates(section, changes, match):
    with pytest.raises(ConfigError, match=re.escape(match)):
        config.replace(config.load(), section, **changes)


def test_replace_error_names_command_line():
    with pytest.raises(ConfigError, match="command line"):
        config.replace(config.load(), "render", spp=0)


# --------------------------------------------------------------------------------------------
# Packaging


def test_requires_python_allows_tomllib():
    pyproject = Path(__file__).resolve().parent.parent / "pyproject.toml"
    with open(pyproject, "rb") as f:
        spec = tomllib.load(f)["project"]["requires-python"]
    m = re.fullmatch(r">=\s*3\.(\d+)", spec.strip())
    assert m, spec
    assert int(m.group(1)) >= 11


def test_camera_model_keys():
    """[camera] model / fov_axis / lens_params: checked; left out of a pinhole's dict (so its
    meta.json and fingerprint are unchanged), written for any other model."""
    cfg = config.load("stomach_fisheye")
    assert (cfg.camera.model == "opencv_fisheye"
            and config.to_dict(cfg)["camera"]["lens_params"] == [0.02, -0.004, 0.0, 0.0])
    assert "model" not in config.to_dict(config.load("stomach"))["camera"]
    assert config.from_dict(config.to_dict(cfg)) == cfg
    with pytest.raises(ConfigError, match="camera.model must be one of"):
        config.replace(cfg, "camera", model="fisheye")
    with pytest.raises(ConfigError, match="takes 3 values"):
        config.replace(cfg, "camera", model="omnidirectional")
    with pytest.raises(ConfigError, match=r"fov_deg must be in \(0, 170\]"):
        config.replace(cfg, "camera", fov_deg=175.0)
    with pytest.raises(ConfigError, match="for a pinhole"):
        config.replace(config.load("stomach"), "camera", fov_deg=170.0)
    from endosim.lens import LensError
    from sim import camera
    with pytest.raises(LensError, match="beyond the lens's fold"):
        camera.model_camera(64, 48, 170.0, "opencv_fisheye", "x", (-0.2, 0.0, 0.0, 0.0))


# --------------------------------------------------------------------------------------------
# [render] sampler


def test_sampler_counts_are_the_ones_mitsuba_takes():
    """sampler_takes must agree with Mitsuba's own rounding, or meta.json's spp would lie."""
    from sim import render
    render.variant()
    import mitsuba as mi
    for sampler in config.SAMPLERS:
        for spp in range(1, 40):
            taken = mi.load_dict({"type": sampler, "sample_count": spp}).sample_count()
            assert config.sampler_takes(sampler, spp) == (taken == spp), (sampler, spp, taken)
            assert config.sampler_count(sampler, spp) == taken, (sampler, spp)


def test_sampler_is_checked_with_its_spp(tmp_path):
    with pytest.raises(config.ConfigError, match=r"render.sampler must be one of independent, .*got 'sobol'"):
        config.load(write(tmp_path / "a.toml", '[render]\nsampler = "sobol"\n'))
    with pytest.raises(config.ConfigError, match=r"a.toml: render.spp 5: sampler multijitter takes .* "
                                                 r"\(it would take 6; the nearest below is 4\)"):
        config.load(write(tmp_path / "a.toml", "[render]\nspp = 5\n"))
    assert config.load(write(tmp_path / "b.toml", '[render]\nspp = 5\nsampler = "independent"\n')).render.spp == 5


def test_sampler_missing_from_an_old_dict_is_independent():
    """A config dict from before the key (an older sequence's meta.json) was rendered with
    "independent"; to_dict leaves that value out, so its fingerprint round-trips unchanged."""
    cfg = config.load()
    old = config.to_dict(config.replace(cfg, "render", sampler="independent"))
    assert "sampler" not in old["render"]
    assert config.from_dict(old).render.sampler == "independent"
    assert config.to_dict(cfg)["render"]["sampler"] == "multijitter"
