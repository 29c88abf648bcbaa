"""The torch-free tables the command line takes its choices from (train/options.py,
real/options.py), tied to what they mirror: the modules that check a value import the same
list, and the trainer's presets are the names offered."""

from __future__ import annotations

from real import options as real_options
from train import options


def test_preset_names_are_the_trainers_presets():
    from train.config import PRESETS
    assert sorted(options.PRESET_NAMES) == sorted(PRESETS)
    assert len(set(options.PRESET_NAMES)) == len(options.PRESET_NAMES)


def test_the_modules_check_values_against_the_same_lists():
    from real import simcol3d
    from train import config as train_config, data, fuse, protocols
    assert train_config.LIGHTS is options.LIGHTS
    assert data.CHANNELS is options.CHANNELS
    assert protocols.PROTOCOLS is options.PROTOCOLS
    assert protocols.SCALING_TO_PROTOCOL is options.SCALING_TO_PROTOCOL
    assert fuse.ALIGNMENTS is options.ALIGNMENTS
    assert simcol3d.CAM_PIXELS is real_options.CAM_PIXELS


def test_export_layouts_are_the_exporters():
    from real import exporters
    from real.exporters import simcol3d
    assert tuple(exporters.LAYOUTS) == real_options.EXPORT_LAYOUTS
    assert simcol3d.export.__defaults__[-1] == real_options.SIMCOL3D_SCENE


def test_the_sfm_tables_are_what_the_pipeline_uses():
    from real import sfm
    from train.config import PRESETS
    assert sfm.SFM_MAPPERS is real_options.SFM_MAPPERS
    assert sfm.SfmSettings().init_min_tri_angle_deg == real_options.SFM_INIT_MIN_TRI_ANGLE_DEG
    assert real_options.SFM_RPE_STRIDE == PRESETS["converge"]["stride"] == PRESETS["medium"]["stride"]


def test_network_size_takes_what_the_networks_take():
    import pytest

    from endosim import EndosimError
    options.network_size("--size", None)
    options.network_size("--size", (96, 64))
    for bad in ((96, 48), (100, 64), (32, 32)):
        with pytest.raises(EndosimError, match=r"^--size \d+x\d+: the networks take sizes divisible by 32"):
            options.network_size("--size", bad)


def test_every_choices_list_of_the_cli_is_its_table():
    """Each option with choices offers exactly its table (a new one fails here until listed)."""
    import argparse

    import cli
    from train.methods import METHODS

    def choices(parser, path=()):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield from choices(sub, (*path, name))
            elif action.choices is not None:
                yield (" ".join(path), action.dest), action.choices

    found = dict(choices(cli.build_parser()))
    expected = {("train", "method"): METHODS, ("train", "preset"): options.PRESET_NAMES,
                ("ablate", "preset"): options.PRESET_NAMES, ("train", "channels"): options.CHANNELS,
                ("train", "light"): options.LIGHTS, ("eval", "protocol"): options.PROTOCOLS,
                ("eval", "scaling"): tuple(options.SCALING_TO_PROTOCOL), ("fuse", "align"): options.ALIGNMENTS,
                ("import simcol3d", "cam_pixels"): real_options.CAM_PIXELS,
                ("export", "layout"): real_options.EXPORT_LAYOUTS,
                ("sfm", "mapper"): real_options.SFM_MAPPERS, ("sfm", "scale"): real_options.SFM_SCALES,
                ("sfm", "depth"): real_options.SFM_DEPTHS}
    assert {key: tuple(c) for key, c in found.items()} == expected
    assert all(found[key] is expected[key] for key in expected if key != ("eval", "scaling"))
