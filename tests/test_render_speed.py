"""benchmarks/render_speed.py's error-versus-spp table runs on the current renderer (it once
imported a function that had gone) with a cell for every count each sampler takes, and encodes
frames as the command writes them (exposure, tone curve, 8-bit sRGB)."""

from __future__ import annotations

import numpy as np

from conftest import load_benchmark, small_config
from endosim import config

render_speed = load_benchmark("render_speed")


def test_error_table_has_a_cell_for_every_count_each_sampler_takes(capsys):
    render_speed.error_table(small_config(width=24, height=16), seed=1, n=4, frames=2)
    rows = {line.split("|")[1].strip(): line.split("|")[2:-1] for line in capsys.readouterr().out.splitlines()
            if line.startswith("| ") and not line.startswith("| sampler")}
    assert set(rows) == set(config.SAMPLERS)
    for sampler, cells in rows.items():
        for spp, cell in zip(render_speed.TABLE_SPP, cells):
            if not config.sampler_takes(sampler, spp):
                assert not cell.strip()
                continue
            error = float(cell.split()[0])
            assert 0 <= error <= 1 and np.isfinite(error), (sampler, spp, cell)


def test_encoded_is_exposure_then_tone_curve_then_8_bit_srgb():
    from sim.generate import srgb_encode
    from sim.sensor import tone_curve
    linear = np.linspace(0, 0.8, 4 * 5 * 3, dtype=np.float32).reshape(4, 5, 3)
    got = render_speed.encoded(linear, 1.5, (0.6, 1.6))
    assert np.array_equal(got, srgb_encode(tone_curve(linear * np.float32(1.5), 0.6, 1.6)) / 255.0)
    assert not np.array_equal(got, srgb_encode(linear * np.float32(1.5)) / 255.0)   # the curve is applied
