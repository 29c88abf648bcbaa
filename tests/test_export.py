"""`endosim export`: every layout read back by its importer gives the sequence again within the
layout's quantisation (poses 1e-6 mm, depth half a code, K exact, colour exact except SCARED's
video), and `endosim check` calls the copy consistent; planted convention errors (a transposed
rotation, Unity's y not flipped, a half-pixel shift, TUM's quaternion order) fail that round trip;
clipping, refusals and --overwrite. Driven through the command's own parser and run (cli/export.py)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from cli import export as export_command
from endosim import EndosimError, format as fmt
from endosim.check import check_sequence
from endosim.writer import write_sequence
from real.exporters import EXPORT_FILE, c3vd, simcol3d, tum

# the layout's half code (mm): what quantised depth may differ by
HALF_CODE = {"c3vd": 0.5 * 100 / 65535, "simcol3d": 0.5 * 200 / 255, "tum": 0.1, "scared": 1e-4, "colmap": 1e-3}
LAYOUTS = tuple(HALF_CODE)


@pytest.fixture(scope="module")
def spot_tiny(tmp_path_factory):
    """10 spotlit frames at 64 x 64 (the alignment check needs shading; a flat-lit render is not checked)."""
    from conftest import small_config
    from sim.generate import generate_sequence
    out = tmp_path_factory.mktemp("spot_tiny") / "seq"
    generate_sequence(small_config("stomach", 64, 64, spp=2), 2, out, 10, progress=False)
    return out


def cli(*argv):
    """Parse and run `export ...` through the command's own parser and run (errors raise)."""
    parser = argparse.ArgumentParser(prog="endosim")
    export_command.add(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["export", *map(str, argv)])
    args.func(args)


def import_back(layout, out, seq, dst):
    """The layout's importer, as EXPORT.md says to run it."""
    from real.c3vd import import_c3vd
    from real.reference import import_reference
    from real.scared import import_scared
    from real.simcol3d import import_simcol3d
    from real.tum import import_tum
    s = fmt.read_sequence(seq)
    if layout == "c3vd":
        K = tuple(float(v) for v in (out / c3vd.INTRINSICS_FILE).read_text().split(","))
        import_c3vd(out, dst, intrinsics=K, fps=s.fps, progress=False)
    elif layout == "simcol3d":
        import_simcol3d(out / "Frames_S1", dst, fps=s.fps, progress=False)
    elif layout == "scared":
        import_scared(out, dst, fps=s.fps, progress=False)
    elif layout == "tum":
        import_tum(out, dst, progress=False)
    else:
        import_reference(out, seq / fmt.MESH_FILE, seq / fmt.RGB_DIR, dst, fps=s.fps)
    return fmt.read_sequence(dst)


def assert_round_trip(layout, seq, back):
    """import(export(seq)) == seq within the layout's documented quantisation."""
    a = fmt.read_sequence(seq)
    assert len(back) == len(a) and (back.width, back.height) == (a.width, a.height)
    np.testing.assert_array_equal(back.K, a.K)
    # SCARED's world is the keyframe's camera (docs/export.md)
    P = np.linalg.inv(a.poses[0]) @ a.poses if layout == "scared" else a.poses
    assert np.abs(back.poses[:, :3, 3] - P[:, :3, 3]).max() < 1e-6, "translations differ"
    assert np.abs(back.poses[:, :3, :3] - P[:, :3, :3]).max() < 1e-9, "rotations differ"
    assert np.abs(back.timestamps - a.timestamps).max() < 1e-6
    frames = [0] if layout == "scared" else range(len(a))   # SCARED ships frame 0's depth only
    for i in frames:
        da, db = a.depth(i), back.depth(i)
        assert ((da > 0) == (db > 0)).all(), f"frame {i}: valid pixels differ"
        assert np.abs(da - db).max() <= HALF_CODE[layout] * (1 + 1e-5) + 1e-5, f"frame {i}: depth"
        ra, rb = a.rgb(i).astype(int), back.rgb(i).astype(int)
        if layout == "scared":
            assert np.abs(ra - rb).mean() < 8, "mp4 colour too far off"
        else:
            np.testing.assert_array_equal(ra, rb)


@pytest.mark.parametrize("layout", LAYOUTS)
def test_round_trip_and_check(layout, spot_tiny, tmp_path):
    out = tmp_path / layout
    cli(spot_tiny, "--layout", layout, "--out", out)
    back = import_back(layout, out, spot_tiny, tmp_path / "back")
    assert_round_trip(layout, spot_tiny, back)
    text = (out / EXPORT_FILE).read_text()
    assert str(spot_tiny.resolve()) in text and "## Clipped or lost" in text
    result = check_sequence(back.path)
    verdicts = {k: result[k]["verdict"].status for k in ("photometric", "depth", "alignment")}
    if layout == "scared":
        # frames 1-9's depth is the keyframe cloud splatted to the nearest pixel (0.04 mm median):
        # at this tiny motion a transposed pose fits about as well, so the depth check may only be "suspect"
        assert verdicts["photometric"] == verdicts["alignment"] == "consistent"
        assert verdicts["depth"] != "inconsistent" and result["depth"]["stored_mm"] < 0.1
    else:
        assert set(verdicts.values()) == {"consistent"}, verdicts


def transposed_rotation(P):
    Q = np.array(P, dtype=np.float64)
    Q[:3, :3] = Q[:3, :3].T
    return ",".join(map(c3vd.number, Q.T.ravel()))


def unity_without_flip(poses):
    P = np.asarray(poses, np.float64)
    return P[:, :3, 3] / 10, simcol3d.rotation_to_quat(P[:, :3, :3])


_groundtruth_line = tum.groundtruth_line


def w_first(t, P):
    fields = _groundtruth_line(t, P).split()
    return " ".join(fields[:4] + [fields[7]] + fields[4:7])


PLANTED = {"c3vd: transposed rotation": ("c3vd", c3vd, "pose_line", transposed_rotation),
           "simcol3d: Unity's y not flipped": ("simcol3d", simcol3d, "opencv_to_unity", unity_without_flip),
           "simcol3d: half-pixel shift left out": ("simcol3d", simcol3d, "CORNER_SHIFT", 0.0),
           "tum: quaternion w first": ("tum", tum, "groundtruth_line", w_first)}


@pytest.mark.parametrize("name", PLANTED)
def test_a_planted_convention_error_fails_the_round_trip(name, spot_tiny, tmp_path, monkeypatch):
    layout, module, attr, wrong = PLANTED[name]
    monkeypatch.setattr(module, attr, wrong)
    out = tmp_path / layout
    cli(spot_tiny, "--layout", layout, "--out", out)
    back = import_back(layout, out, spot_tiny, tmp_path / "back")
    with pytest.raises(AssertionError):
        assert_round_trip(layout, spot_tiny, back)


def test_conventions_against_hand_values():
    P = np.eye(4)
    P[:3, 3] = [1.0, 2.0, 3.0]
    assert c3vd.pose_line(P).split(",")[12:15] == ["1", "2", "3"]      # column-major: translation 13-15
    pos, q = simcol3d.opencv_to_unity(P[None])
    np.testing.assert_allclose(pos[0], [0.1, -0.2, 0.3])                 # cm, Unity's y up
    K = np.array([[200.0, 0, 237.0], [0, 200.0, 237.0], [0, 0, 1]])
    assert simcol3d.cam_line(K)[0] == "200 0 200 0 237.5 237.5 0 0 1"   # SimCol3D's own line
    assert tum.groundtruth_line(0.5, P).split() == ["0.500000", "0.001", "0.002", "0.0030000000000000001",
                                                    "0", "0", "0", "1"]


def test_depth_codes_and_clipping(spot_tiny, tmp_path, capsys):
    q = c3vd.depth_quantiser()
    np.testing.assert_array_equal(q(np.array([0.0, 50.0, 99.9999, 150.0]), "x.tiff"), [0, 32768, 65535, 65535])
    s = simcol3d.depth_quantiser()
    np.testing.assert_array_equal(s(np.array([0.0, 100.4, 200.0, 250.0]), "y.png"), [0, 128 * 256, 65280, 0])
    # a sequence deeper than C3VD's 100 mm: clipped to the clamp code, said once, in EXPORT.md
    deep = tmp_path / "deep"
    a = fmt.read_sequence(spot_tiny)
    meta = dict(a.meta, depth_range_mm=[0.0, 1000.0])
    write_sequence(deep, rgbs=(a.rgb(i) for i in range(len(a))), depths=(4 * a.depth(i) for i in range(len(a))),
                   timestamps=a.timestamps, poses=a.poses, meta=meta)
    cli(deep, "--layout", "c3vd", "--out", tmp_path / "c3vd")
    err = capsys.readouterr().err
    assert err.count("warning") == 1 and "beyond 100 mm" in err and "_depth.tiff" in err
    assert "beyond 100 mm" in (tmp_path / "c3vd" / EXPORT_FILE).read_text()
    back = import_back("c3vd", tmp_path / "c3vd", deep, tmp_path / "back")
    far = 4 * a.depth(0) >= 100
    assert far.any() and (back.depth(0)[far] == 0).all()


def test_a_lens_the_layout_cannot_express_is_refused(tiny_fisheye, tmp_path):
    for layout in ("c3vd", "simcol3d", "scared", "tum"):
        with pytest.raises(EndosimError, match="camera model OPENCV_FISHEYE cannot be expressed"):
            cli(tiny_fisheye, "--layout", layout, "--out", tmp_path / layout)
        assert not (tmp_path / layout).exists()
    cli(tiny_fisheye, "--layout", "colmap", "--out", tmp_path / "colmap")     # COLMAP has the model
    assert "OPENCV_FISHEYE" in (tmp_path / "colmap" / "cameras.txt").read_text()


def test_never_overwrites_what_it_did_not_make(spot_tiny, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("keep")
    with pytest.raises(EndosimError, match="--overwrite"):
        cli(spot_tiny, "--layout", "tum", "--out", out)
    assert sorted(p.name for p in out.iterdir()) == ["mine.txt"]
    cli(spot_tiny, "--layout", "tum", "--out", out, "--overwrite")
    assert (out / "mine.txt").read_text() == "keep" and (out / "groundtruth.txt").is_file()
    cli(spot_tiny, "--layout", "tum", "--out", out)                  # its own output: replaced
    with pytest.raises(EndosimError, match="export --layout tum"):   # another layout's: refused
        cli(spot_tiny, "--layout", "c3vd", "--out", out)
    record = json.loads((out / ".endosim-made-by.json").read_text())
    assert record["inputs"] == [str(spot_tiny.resolve())]
    with pytest.raises(EndosimError, match="inside the input"):
        cli(spot_tiny, "--layout", "tum", "--out", spot_tiny / "tum")
