"""The auto-exposure loop (issue 29 item 3): each frame is metered on itself (meter_exposure)
and the exposure follows that target through a first-order causal filter in log space with
[render] exposure_time_constant seconds (sim.generate.auto_exposure). Pinned here: the filter
itself, that a render applies it to the metered values, that frame k does not depend on --n
or on later frames, that 0 is per-frame metering exactly, and that a resumed render gives the
uninterrupted one's exposures."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import small_config
from endosim import config, format as fmt
from endosim.tomlconfig import ConfigError
from sim.generate import auto_exposure, generate_sequence

SEED = 1
FPS = 30.0
# Short enough that the loop visibly lags the metering within a few test frames (a = 0.28)
FAST = 0.1


def metering(n: int = 40) -> list[float]:
    """A metered target that jumps around, as a scope moving past near walls does."""
    rng = np.random.default_rng(0)
    return np.exp(rng.normal(0.0, 0.5, n)).tolist()


# --------------------------------------------------------------------------------------------
# The filter


def test_time_constant_zero_is_per_frame_metering_exactly():
    m = metering()
    assert auto_exposure(m, FPS, 0.0) == m


def test_first_frame_is_its_own_metering_and_the_update_is_the_log_space_step():
    m = metering()
    tau = 0.5
    e = auto_exposure(m, FPS, tau)
    assert e[0] == m[0]
    a = 1 - math.exp(-1 / (FPS * tau))
    for k in range(1, len(m)):
        want = math.log(e[k - 1]) + a * (math.log(m[k]) - math.log(e[k - 1]))
        assert math.isclose(math.log(e[k]), want, rel_tol=0, abs_tol=1e-12)


def test_the_loop_is_causal_and_prefix_stable():
    """Changing frame k + 5's metering changes no exposure before it; rendering fewer frames
    gives the same exposures for the frames it has."""
    m = metering()
    e = auto_exposure(m, FPS, 1.0)
    k = 10
    changed = list(m)
    changed[k + 5] *= 8.0
    e2 = auto_exposure(changed, FPS, 1.0)
    assert e2[:k + 5] == e[:k + 5] and e2[k + 5] != e[k + 5]
    assert auto_exposure(m[:k], FPS, 1.0) == e[:k]


def test_a_step_is_followed_with_the_time_constant():
    """After one time constant the exposure has covered 1 - 1/e of a step in log exposure,
    whichever way it goes (a ratio up and the same ratio down are mirror images)."""
    tau, frames = 0.5, 15           # 15 frames at 30 fps = 0.5 s
    up = auto_exposure([1.0] + [4.0] * frames, FPS, tau)
    down = auto_exposure([1.0] + [0.25] * frames, FPS, tau)
    assert math.isclose(math.log(up[frames]) / math.log(4.0), 1 - math.exp(-1), rel_tol=1e-9)
    assert math.isclose(up[frames] * down[frames], 1.0, rel_tol=1e-12)
    # it depends on the time in seconds, not on frames: twice the fps, twice the frames
    assert math.isclose(auto_exposure([1.0] + [4.0] * (2 * frames), 2 * FPS, tau)[-1], up[-1], rel_tol=1e-9)


def test_a_constant_metering_stays_put():
    assert np.allclose(auto_exposure([0.7] * 50, FPS, 2.0), 0.7, rtol=1e-12, atol=0)
    assert auto_exposure([1.0] * 50, FPS, 2.0) == [1.0] * 50       # flat light: exactly 1


def test_negative_time_constant_is_one_clear_error(tmp_path):
    scene = tmp_path / "bad.toml"
    scene.write_text("[render]\nexposure_time_constant = -1\n")
    with pytest.raises(ConfigError, match=r"^.*bad\.toml: render\.exposure_time_constant must be >= 0 "
                                          r"seconds \(0: no smoothing\), got -1$"):
        config.load(scene)


def test_a_config_without_the_key_is_per_frame_metering():
    """Sequences made before the key were metered per frame: a config dict without it (their
    meta.json) reads as 0, and a scene at 0 keeps their fingerprint (to_dict leaves it out)."""
    d = config.to_dict(config.replace(config.load("stomach"), "render", exposure_time_constant=1.5))
    assert d["render"]["exposure_time_constant"] == 1.5
    del d["render"]["exposure_time_constant"]
    old = config.from_dict(d)
    assert old.render.exposure_time_constant == 0
    assert "exposure_time_constant" not in config.to_dict(old)["render"]


# --------------------------------------------------------------------------------------------
# Renders


def with_time_constant(tau: float):
    return config.replace(small_config("stomach", 48, 40), "render", exposure_time_constant=tau)


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    """The small stomach at time constant 0 (12 frames) and FAST (6 and 12 frames)."""
    root = tmp_path_factory.mktemp("ae")
    for name, tau, n in (("metered", 0.0, 12), ("fast6", FAST, 6), ("fast12", FAST, 12)):
        generate_sequence(with_time_constant(tau), SEED, root / name, n, progress=False)
    return {name: fmt.read_sequence(root / name) for name in ("metered", "fast6", "fast12")}


def test_a_render_applies_the_loop_to_each_frames_own_metering(renders):
    """At 0 each frame's exposure is its own metering (test_randomize pins that against
    meter_exposure); at FAST the exposures are the loop over those same values, and differ
    from them (the loop is on)."""
    metered = renders["metered"].meta["exposures"]
    smoothed = renders["fast12"].meta["exposures"]
    assert smoothed == auto_exposure(metered, renders["fast12"].meta["fps"], FAST)
    assert smoothed[0] == metered[0]
    assert all(abs(math.log(s / m)) > 1e-6 for s, m in zip(smoothed[1:], metered[1:]))
    assert renders["fast12"].meta["source"]["config"]["render"]["exposure_time_constant"] == FAST


def test_a_smoothed_frame_does_not_depend_on_the_number_of_frames(renders):
    """Frame k of --n 6 is byte for byte frame k of --n 12, exposure included."""
    short, long = renders["fast6"], renders["fast12"]
    assert short.meta["exposures"] == long.meta["exposures"][:6]
    for k in range(6):
        assert np.array_equal(short.rgb(k), long.rgb(k)), f"frame {k} differs"


def interrupted(out, cfg, frames: int, monkeypatch, images: int) -> None:
    """Render into out, interrupted (KeyboardInterrupt) before image number images + 1."""
    real, calls = fmt.write_rgb, []

    def write_rgb(seq, i, rgb):
        calls.append(i)
        if len(calls) > images:
            raise KeyboardInterrupt
        return real(seq, i, rgb)

    monkeypatch.setattr(fmt, "write_rgb", write_rgb)
    with pytest.raises(KeyboardInterrupt):
        generate_sequence(cfg, SEED, out, frames, progress=False)
    monkeypatch.undo()


@pytest.mark.parametrize("record", ["kept", "lost"])
def test_a_resumed_render_has_the_uninterrupted_exposures(renders, tmp_path, monkeypatch, record):
    """Interrupted after frame 2 of 12, resumed: the exposures and frames are the
    uninterrupted render's, although the loop's state at frame 3 comes from frames the resumed
    call does not render. The progress record holds the metered values (what the loop needs);
    "lost" deletes it, and the frames on disk are metered again on a re-render."""
    cfg = with_time_constant(FAST)
    out = tmp_path / "resumed"
    interrupted(out, cfg, 12, monkeypatch, images=3)
    assert sorted(p.name for p in (out / fmt.RGB_DIR).iterdir()) == ["000000.png", "000001.png", "000002.png"]
    progress = out / fmt.EXPOSURES_PROGRESS_FILE
    recorded = {int(k): v for k, v in json.loads(progress.read_text()).items()}
    metered = renders["metered"].meta["exposures"]
    assert set(recorded) >= {0, 1, 2}
    assert recorded == {i: metered[i] for i in recorded}      # the metered values, not the applied
    if record == "lost":
        progress.unlink()
    generate_sequence(cfg, SEED, out, 12, progress=False)
    assert not progress.exists()
    seq, full = fmt.read_sequence(out), renders["fast12"]
    assert seq.meta["exposures"] == full.meta["exposures"]
    for k in range(12):
        assert np.array_equal(seq.rgb(k), full.rgb(k)), f"frame {k} differs"
