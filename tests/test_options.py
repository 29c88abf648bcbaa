"""The torch-free tables the command line takes its choices from (train/options.py,
real/options.py), tied to what they mirror: the modules that check a value import the same
list, and the trainer's presets are the names offered."""

from __future__ import annotations

from real import options as real_options
from train import options


def test_preset_names_are_the_trainers_presets():
    from train.trainer import PRESETS
    assert sorted(options.PRESET_NAMES) == sorted(PRESETS)
    assert len(set(options.PRESET_NAMES)) == len(options.PRESET_NAMES)


def test_the_modules_check_values_against_the_same_lists():
    from real import simcol3d
    from train import data, fuse, protocols, trainer
    assert trainer.LIGHTS is options.LIGHTS
    assert data.CHANNELS is options.CHANNELS
    assert protocols.PROTOCOLS is options.PROTOCOLS
    assert protocols.SCALING_TO_PROTOCOL is options.SCALING_TO_PROTOCOL
    assert fuse.ALIGNMENTS is options.ALIGNMENTS
    assert simcol3d.CAM_PIXELS is real_options.CAM_PIXELS


def test_network_size_takes_what_the_networks_take():
    import pytest
    from endosim import EndosimError
    options.network_size("--size", None)
    options.network_size("--size", (96, 64))
    for bad in ((96, 48), (100, 64), (32, 32)):
        with pytest.raises(EndosimError, match=r"^--size \d+x\d+: the networks take sizes divisible by 32"):
            options.network_size("--size", bad)
