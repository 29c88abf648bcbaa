"""endosim check: exact renders are consistent on every check, through a pinhole and a
160-degree fisheye; planted faults fire the check that matches them (a 2 px depth shift,
transposed poses, a focal length 5 % off, range stored where z-depth is declared)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import FISHEYE_CAMERA, small_config
from endosim import channels, config, format as fmt, lens as L
from endosim.channels import Camera
from endosim.check import (
    CHECKS,
    check_sequence,
    depth_check,
    depth_coverage,
    frame_pairs,
    lit,
    perturbations,
    readings,
    warp_error,
    within_field,
)
from endosim.writer import write_sequence


def planted(src_path, out, depth=None, poses=None, K=None):
    """A copy of a sequence with one fault: depth maps, poses or K changed."""
    src = fmt.read_sequence(src_path)
    meta = dict(src.meta)
    meta["K"] = (src.K if K is None else K(src.K.copy())).tolist()
    P = src.poses.copy() if poses is None else poses(src.poses.copy())
    write_sequence(out, rgbs=(src.rgb(i) for i in range(len(src))),
                   depths=((d if depth is None else depth(d)) for d in (src.depth(i) for i in range(len(src)))),
                   timestamps=src.timestamps, poses=P, meta=meta)
    return out


def transposed(P):
    P[:, :3, :3] = np.swapaxes(P[:, :3, :3], 1, 2)
    return P


def focal(f):
    def scaled(K):
        K[0, 0] *= f
        K[1, 1] *= f
        return K
    return scaled


def shifted_2px(d):
    """The depth map moved 2 px to the right (the first 2 columns: no depth)."""
    out = np.zeros_like(d)
    out[:, 2:] = d[:, :-2]
    return out


def as_range(K):
    """z-depth -> range along the pixel's ray (the values a pinhole sequence must not store)."""
    def convert(d):
        rays = channels.pixel_rays(K, L.Lens(), d.shape[::-1])
        return (d / rays[..., 2]).astype(np.float32)
    return convert


def render(tmp_path_factory, name, scene, seed, frames, camera=None):
    from sim.generate import generate_sequence
    cfg = small_config(scene, 64, 64, spp=2)
    cfg = config.replace(cfg, "camera", **camera) if camera else cfg
    out = tmp_path_factory.mktemp(name) / "seq"
    generate_sequence(cfg, seed, out, frames, progress=False)
    return out


@pytest.fixture(scope="module")
def tiny_spot(tmp_path_factory):
    """6 spotlit frames at 64 x 64: the shading edges of the alignment check (tiny_seq is flat-lit)."""
    return render(tmp_path_factory, "spot", "stomach", 2, 6)


@pytest.fixture(scope="module")
def wide_spot(tmp_path_factory):
    """6 spotlit frames at 64 x 64 through the 160-degree fisheye (range depth): its corners look
    ~108 degrees off the axis, beyond the light's 70-degree cone."""
    return render(tmp_path_factory, "wide_spot", "stomach", 2, 6, FISHEYE_CAMERA)


def statuses(result):
    return {k: result[k]["verdict"].status for k in ("photometric", "depth", "alignment")}


def texts(result):
    return {k: result[k]["verdict"].text() for k in ("photometric", "depth", "alignment")}


@pytest.mark.parametrize("which", ["tiny_spot", "wide_spot"])
def test_rendered_sequences_are_consistent(which, request):
    # measured (tiny_spot, wide_spot): photometric true / perturbed at most 0.71, 0.56 (a verdict
    # "consistent" needs < 0.98), best misreading / stored depth 1.09, 1.12 (>= 0.95), stored
    # disagreement 0.004-0.005 % of the depth (1 %), alignment offset 0.055, 0.078 px (0.3 here, 0.5
    # suspect); tiny_seq, tiny_fisheye below: 0.64, 0.90 and 1.06, 2.2. The AVX2 stack moves
    # none of them past 1e-5.
    result = check_sequence(request.getfixturevalue(which))
    assert statuses(result) == {"photometric": "consistent", "depth": "consistent", "alignment": "consistent"}, \
        texts(result)
    assert np.hypot(*result["alignment"]["offset_px"]) < 0.3
    for d in result["photometric"]["gaps"].values():               # a strict minimum at the truth
        assert all(r < 1 for r in d["true_over_perturbed"].values())


@pytest.mark.parametrize("which", ["tiny_seq", "tiny_fisheye"])
def test_flat_lit_renders_are_consistent_where_they_can_be_checked(which, request):
    """A flat-lit image is the albedo: the warp and the depth are checked (exact: consistent),
    the RGB/depth alignment is not (its edges do not follow the depth's)."""
    result = check_sequence(request.getfixturevalue(which))
    assert statuses(result) == {"photometric": "consistent", "depth": "consistent", "alignment": "not checked"}, \
        texts(result)
    assert "flat-lit" in result["alignment"]["verdict"].why


def one_in_a_hundred(d):
    """Depth kept on one pixel in 100 (a 10 x 10 grid's corners), as an SfM point reference's."""
    out = np.zeros_like(d)
    out[::10, ::10] = d[::10, ::10]
    return out


def test_sparse_depth_is_not_checked_and_says_why(tiny_spot, tmp_path):
    seq = planted(tiny_spot, tmp_path / "sparse", depth=one_in_a_hundred)
    coverage = depth_coverage(fmt.read_sequence(seq))
    assert 0.005 < coverage < 0.015 and depth_coverage(fmt.read_sequence(tiny_spot)) > 0.9
    result = check_sequence(seq)
    assert statuses(result) == dict.fromkeys(CHECKS, "not checked")
    assert all(f"sparse depth: {100 * coverage:.2g} % of the pixels" in result[k]["verdict"].why for k in CHECKS)


@pytest.mark.parametrize("which, tol", [("tiny_spot", 0.3), ("wide_spot", 0.5)])
def test_a_2px_depth_shift_fires_the_alignment_check(which, tol, request, tmp_path):
    result = check_sequence(planted(request.getfixturevalue(which), tmp_path / "s", depth=shifted_2px))
    al = result["alignment"]
    assert al["verdict"].status == "inconsistent" and "offset from the image" in al["verdict"].why
    assert al["offset_px"] == pytest.approx([2.0, 0.0], abs=tol)     # measured x 2.05 (tiny), 1.94 (wide)


@pytest.mark.parametrize("which", ["tiny_seq", "wide_spot"])
def test_transposed_poses_fire_the_depth_check(which, request, tmp_path):
    result = check_sequence(planted(request.getfixturevalue(which), tmp_path / "t", poses=transposed))
    dep = result["depth"]
    assert dep["verdict"].status == "inconsistent" and dep["preferred"] == "transposed pose"
    assert dep["readings_mm"]["transposed pose"] < 0.2 * dep["stored_mm"]   # measured 0.013, 0.018


def test_range_stored_as_z_depth_fires_the_depth_check(tiny_spot, tmp_path):
    """The classic fault: ray length written where z-depth is declared. The reading of the other
    kind undoes it; on the true data (and on the fisheye's range) it is clearly worse."""
    src = fmt.read_sequence(tiny_spot)
    dep = depth_check(fmt.read_sequence(planted(tiny_spot, tmp_path / "r", depth=as_range(src.K))))
    assert dep["verdict"].status == "inconsistent" and dep["preferred"] == "depth read as range", dep["verdict"].text()
    exact = depth_check(src)["readings_mm"]
    assert exact["depth read as range"] > 5 * exact["centre +0.5 px"]       # measured 41x


@pytest.mark.parametrize("f, fix", [(1.05, "focal x 0.95"), (0.95, "focal x 1.05")])
def test_a_focal_length_5_percent_off_fires_the_depth_check(tiny_seq, tmp_path, f, fix):
    seq = fmt.read_sequence(planted(tiny_seq, tmp_path / "f", K=focal(f)))
    dep = depth_check(seq)      # measured: the fix reads 0.43 of the stored disagreement (prefer < 0.8), the next 0.78
    assert dep["verdict"].status == "inconsistent" and dep["preferred"] == fix, dep["verdict"].text()


def test_wide_angle_readings_are_of_the_other_depth_kind(wide_spot):
    dep = depth_check(fmt.read_sequence(wide_spot))
    assert "depth read as z" in dep["readings_mm"] and "depth read as range" not in dep["readings_mm"]
    assert dep["readings_mm"]["depth read as z"] > 20 * dep["stored_mm"]    # measured 37.5x


def test_the_compared_pixels_are_lit_and_within_60_degrees(wide_spot):
    seq = fmt.read_sequence(wide_spot)
    field = within_field(Camera.of(seq), (64, 64))
    rays = L.pixel_ray_grid(seq.K, seq.lens, (64, 64))
    angle = np.degrees(np.arccos(rays[..., 2]))
    assert field.any() and (~field).any() and np.array_equal(field, angle <= 60.0)
    K = np.array([[26.9, 0, 31.5], [0, 26.9, 31.5], [0, 0, 1]])           # the 100-degree pinhole
    assert within_field(Camera(K), (64, 64)).all()
    rgb = np.full((32, 32, 3), 128, np.uint8)
    rgb[:, :8] = 0                                                         # a black border
    shown = lit(rgb)
    assert not shown[:, :10].any() and shown[:, 10:].all()                 # and 2 px of its rim


def test_the_warp_and_its_perturbations(tiny_seq):
    """At the truth the warp of a frame onto itself is exact; the perturbation set is +-1 of each."""
    seq = fmt.read_sequence(tiny_seq)
    err, seen = warp_error(seq.rgb(3), seq.rgb(3), seq.depth(3), seq.depth(3), np.eye(4), Camera.of(seq))
    assert err == pytest.approx(0.0, abs=1e-12) and seen.sum() > 0.9 * 64 * 64
    shifted, used = warp_error(seq.rgb(3), seq.rgb(3), seq.depth(3), seq.depth(3), np.eye(4), Camera.of(seq),
                               (1.0, 0.0), pixels=seen)
    assert shifted > 0.001 and not (used & ~seen).any()            # scored on the truth's pixels only
    names = list(perturbations())
    assert len(names) == 16 and "+1 px u" in names and "-1 deg z" in names and "-1 mm y" in names
    T = perturbations()["+1 mm x"][0]
    np.testing.assert_allclose(T[:3, 3], [1, 0, 0])
    R = perturbations()["+1 deg y"][0][:3, :3]
    assert np.degrees(np.arccos((np.trace(R) - 1) / 2)) == pytest.approx(1.0)
    assert frame_pairs(10, 4, 6) == [(0, 4), (1, 5), (2, 6), (3, 7), (4, 8), (5, 9)]
    assert frame_pairs(3, 4) == []


def test_readings_leave_out_what_equals_the_stored_one():
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 31.5], [0, 0, 1]])
    assert "fx, fy swapped" not in readings(Camera(K))              # fx = fy: the same K
    K[1, 1] = 90.0
    swapped = readings(Camera(K))["fx, fy swapped"][0]
    assert swapped.K[0, 0] == 90.0 and swapped.K[1, 1] == 100.0 and swapped.depth_kind == "z"
    assert readings(Camera(K))["centre -0.5 px"][0].K[0, 2] == 31.0
    other = readings(Camera(K))["depth read as range"][0]
    assert other.depth_kind == "range" and np.array_equal(other.K, K)
    assert K[0, 2] == 31.5                                          # a reading copies K, never edits it


def test_cli_check_writes_a_report_replaces_its_own_and_refuses_another(tiny_spot, tmp_path, capsys, monkeypatch):
    from cli import main
    monkeypatch.chdir(tmp_path)
    out = tmp_path / f"check_{tiny_spot.name}"           # the default place
    assert main(["check", str(tiny_spot)]) == 0
    text = capsys.readouterr().out
    assert "photometric  consistent" in text and "alignment    consistent" in text
    saved = json.loads((out / "check.json").read_text())
    assert saved["depth"]["verdict"]["status"] == "consistent"
    assert (out / "check.png").stat().st_size > 5000 and (out / "check.txt").read_text().startswith(str(tiny_spot))
    (out / "check.json").write_text("{}")                 # an earlier report (here: a stand-in)
    assert main(["check", str(tiny_spot)]) == 0           # run again: its own report is replaced
    assert json.loads((out / "check.json").read_text()) == saved
    # another sequence of the same name has the same default place: refused before any work
    other = planted(tiny_spot, tmp_path / "elsewhere" / tiny_spot.name)
    before = (out / "check.json").read_bytes()
    capsys.readouterr()
    assert main(["check", str(other)]) == 1
    err = capsys.readouterr().err
    assert f"holds the output of `endosim check` of {tiny_spot.resolve()}; pass --overwrite" in err, err
    assert (out / "check.json").read_bytes() == before


def test_cli_check_strict_and_bad_input(tiny_spot, tmp_path, capsys):
    from cli import main
    bad = planted(tiny_spot, tmp_path / "t", poses=transposed)
    assert main(["check", str(bad), "--out", str(tmp_path / "r"), "--strict"]) == 1
    assert "not every check is consistent" in capsys.readouterr().err
    # no depth: refused before anything is written
    src = fmt.read_sequence(tiny_spot)
    meta = {**src.meta, "depth": "none"}
    fmt.write_meta(tmp_path / "t", meta)
    assert main(["check", str(tmp_path / "t"), "--out", str(tmp_path / "none")]) == 1
    assert "nothing to check" in capsys.readouterr().err and not (tmp_path / "none").exists()
    # relative depth: the checks in mm between frames are not run, the alignment (free of any
    # depth scale) still is, and still fires on a 2 px shift
    fmt.write_meta(tmp_path / "t", {**src.meta, "depth_unit": "relative"})
    result = check_sequence(tmp_path / "t")
    for name in ("photometric", "depth"):
        assert result[name]["verdict"].status == "not checked" and "'relative', not mm" in result[name]["verdict"].why
    assert result["alignment"]["verdict"].status == "consistent"     # depth itself is untouched
    # --strict: exit 1 unless every check is consistent, and "not checked" is not (issue 27, 9)
    assert main(["check", str(tmp_path / "t"), "--out", str(tmp_path / "rel"), "--strict"]) == 1
    assert ("not every check is consistent (--strict): photometric (not checked), depth (not checked)"
            in capsys.readouterr().err)
    assert (tmp_path / "rel" / "check.png").is_file()
    assert "not checked" in (tmp_path / "rel" / "check.txt").read_text()
    shifted = planted(tiny_spot, tmp_path / "s", depth=lambda d: shifted_2px(d) * 0.01)
    fmt.write_meta(shifted, {**src.meta, "depth_unit": "relative"})
    assert check_sequence(shifted)["alignment"]["verdict"].status == "inconsistent"
