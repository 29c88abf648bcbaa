"""What train's options may be, without importing torch, so the command line can offer and check
them before torch is loaded: the names each option takes (the modules that use them import them
from here, so each list is written once) and the image sizes the networks take.

PRESET_NAMES mirrors the keys of train.config.PRESETS;
tests/test_options.py ties the two. The training methods have their own table, train.methods.
"""

from __future__ import annotations

from endosim import EndosimError

__all__ = [
    "PRESET_NAMES", "LIGHTS", "CHANNELS", "PROTOCOLS", "SCALING_TO_PROTOCOL", "ALIGNMENTS", "VIEW_INSTALL_HINT",
    "VIEW_MAX_FRAMES", "network_size",
]

PRESET_NAMES = ("paper", "converge", "medium", "small", "smoke")   # train.config.PRESETS
LIGHTS = ("off", "known", "learned")      # the light model of the photometric terms (docs/light.md)
CHANNELS = ("red", "gray", "rgb")         # the networks' input
PROTOCOLS = ("paper", "monodepth2", "scale-shift", "simcol3d")     # how eval aligns and scores
# `--scaling` (the option --protocol replaces) names the depth alignment; each maps onto the
# protocol that uses it. `median` gains monodepth2's depth cap and pose metrics.
SCALING_TO_PROTOCOL = {"sequence": "paper", "median": "monodepth2"}
ALIGNMENTS = ("sim3", "se3")              # how fuse aligns a predicted sequence to its reference
VIEW_INSTALL_HINT = "pip install 'endosim[view]'"     # train.view needs rerun-sdk, an extra
VIEW_MAX_FRAMES = 100      # frames `view` logs by default; a longer sequence is decimated to this many

# The sizes the depth and pose networks take (train/networks.py): divisible by 32 (the encoder's
# five halvings) and at least 64 per side (their decoders' reflection padding needs 2 pixels at 1/32).
NETWORK_STRIDE, NETWORK_MIN_SIDE = 32, 64


def network_size(flag: str, size: tuple[int, int] | None) -> None:
    """An EndosimError naming ``flag`` unless ``size`` (W, H) is one the networks take."""
    if size is None:
        return
    w, h = size
    if w % NETWORK_STRIDE or h % NETWORK_STRIDE or min(w, h) < NETWORK_MIN_SIDE:
        raise EndosimError(f"{flag} {w}x{h}: the networks take sizes divisible by {NETWORK_STRIDE} and at least "
                           f"{NETWORK_MIN_SIDE}x{NETWORK_MIN_SIDE} (e.g. 64x64, 96x64, 288x256)")
