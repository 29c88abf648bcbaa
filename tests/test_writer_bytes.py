"""Every writer of sequences (render, write_sequence, the importers, reference) gives the same
bytes as before the SequenceWriter refactor: the digests below were computed with the code
before it. meta.json is compared after removing what depends on the machine or the folder
(source.versions, the test's temporary paths) and the depth_range_mm key added after the pins
were made; every other file byte for byte.

The digests of what renders or runs a lens model's math (the renders, reference, C3VD's
omnidirectional import) also pin the machine stack they were made on (PINNED_ON_STACK:
tests/pinned_output.render_stack, the Mitsuba build, CPU features and libc, whose last bits
differ between machines), one set per stack; on a stack with none those cases skip. The others
are checked everywhere."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from conftest import small_config
from endosim import format as fmt
from endosim.outputs import MADE_BY_FILE
from endosim.writer import write_sequence
from pinned_output import POSE_ATOL, made_on, render_stack


def _canonical_meta(path: Path, root: Path) -> bytes:
    meta = json.loads(path.read_text())
    meta.get("source", {}).pop("versions", None)
    meta.pop(fmt.DEPTH_RANGE_KEY, None)     # added after these pins, on purpose (declared depth range)
    text = json.dumps(meta, indent=2, sort_keys=True).replace(str(root.resolve()), "<tmp>")
    return text.replace(str(root), "<tmp>").encode()


def digest(folder: Path, root: Path) -> dict[str, str]:
    """{relative file name: sha256 prefix} of every file under folder (hidden ones included),
    but the record of what made an import (endosim.outputs.MADE_BY_FILE: the job's fingerprint,
    absolute source paths and all, added after these pins; checked in test_writer.py)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if not p.is_file() or p.name == MADE_BY_FILE:
            continue
        data = _canonical_meta(p, root) if p.name == fmt.META_FILE else p.read_bytes()
        out[str(p.relative_to(folder))] = hashlib.sha256(data).hexdigest()[:16]
    return out


def combined(d: dict[str, str]) -> str:
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


def make_write_sequence(root: Path) -> Path:
    rng = np.random.default_rng(3)
    n, h, w = 3, 12, 16
    rgbs = [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(n)]
    depths = [rng.uniform(1, 90, (h, w)).astype(np.float32) for _ in range(n)]
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, 3] = rng.normal(size=(n, 3))
    K = [[20.0, 0.0, 7.5], [0.0, 20.0, 5.5], [0.0, 0.0, 1.0]]
    meta = fmt.make_meta(frames=n, width=w, height=h, K=K, fps=30.0, light={"mode": "flat"},
                         source={"generator": "test"})
    return write_sequence(root / "ws", rgbs=rgbs, depths=depths, timestamps=np.arange(n) / 30.0,
                          poses=poses, meta=meta)


def make_render(root: Path, scene: str) -> Path:
    from sim.generate import generate_sequence
    out = root / scene
    generate_sequence(small_config(scene, 32, 24, 2), 7, out, 3, progress=False)
    return out


def make_frames(root: Path) -> Path:
    from real.frames import import_frames
    from test_frames import write_frames
    write_frames(root / "video")
    return import_frames(root / "video", root / "fr", K=(50, 50, 31.5, 31.5), size=None, fps=25.0,
                         overwrite=False, progress=False)


def make_c3vd(root: Path) -> Path:
    from real.c3vd import import_c3vd
    from test_adapters import small_calibration, write_c3vd
    cal = small_calibration()
    write_c3vd(root / "c3vd", cal=cal)
    return import_c3vd(root / "c3vd", root / "c3", calibration=cal, fps=30.0, progress=False)


def make_simcol3d(root: Path) -> Path:
    from real.simcol3d import import_simcol3d
    from test_adapters import write_simcol
    frames, *_ = write_simcol(root / "simcol")
    return import_simcol3d(frames, root / "sc", scene=None, size=None, fps=30.0, cam_pixels="corner",
                           overwrite=False, progress=False)


def make_reference(root: Path) -> Path:
    from real import colmap
    from real.reference import import_reference
    seq = make_render(root, "stomach_flat")
    # drop frame 1 from the model: two parts, so the part folders are pinned too
    model = colmap.read_model(colmap.export_sequence(seq, root / "exported"))
    sparse = colmap.write_model(root / "sparse", list(model.cameras.values()),
                                [im for im in model.images if im.name != "000001.png"])
    return import_reference(sparse, seq / fmt.MESH_FILE, seq / fmt.RGB_DIR, root / "ref").out


MAKERS = {
    "write_sequence": make_write_sequence,
    "render_stomach": lambda root: make_render(root, "stomach"),
    "render_stomach_random": lambda root: make_render(root, "stomach_random"),
    "frames": make_frames,
    "c3vd": make_c3vd,
    "simcol3d": make_simcol3d,
    "reference": make_reference,
}

# computed with the code before the SequenceWriter (commit 86ef9d0) by running this file; the
# rendered ones re-pinned when the scenes' sampler became multijitter (their images and
# meta.json's config.render.sampler changed; with sampler "independent" they give the old pins),
# and the two spotlit ones again for the camera response (per-frame exposure and tone curve:
# their PNGs and meta.json change; flat frames, depth, poses and mesh do not), and the stomach
# once more for its wet mucosa by default (the drawn GGX layer: its PNGs and meta.json's
# randomization change; stomach_random draws its own specular, so its pin stays), and the
# three rendered ones for the translucent look (the albedo's subsurface blur and wider vessels,
# the stomach's colour and tone, stomach_random's wet ranges: PNGs and meta.json change; depth,
# poses and mesh do not), then all of them for the PNG encoder (OpenCV's, Huffman-only: every
# PNG's bytes change, none of their pixels; the other files are as before)
# ... and the stack-dependent ones again on an AVX2 machine (AMD EPYC, no AVX-512) when the
# pins learnt their stack: the code was the same, their bytes were not; then added on an
# AVX-512 one (AMD EPYC), same code. Keyed by the stack, as tests/pinned_output.render_stack.
# The two spotlit ones re-pinned on the AVX2 machine for the auto-exposure loop (frames 1-2's
# exposures and PNGs, meta.json's config.render.exposure_time_constant); their AVX-512 digests
# went with it. On a Zen 5 EPYC (AVX-512, LLVM's "znver5") the code of the AVX2 pins (92a45d8
# and after) gave another reference digest than the one pinned on a Zen 4 AVX-512 EPYC with the
# same features: the JIT targets the CPU model, so the stack now records llvm_cpu, and the
# AVX-512 digests are this Zen 5's, all three added with code whose AVX2 pins hold.
PINNED: dict[str, str] = {
    'c3vd': 'e2757ea6e53f2cd2',   # 7 files: all but poses.txt, which is compared as numbers
    'frames': 'b3832638c1b068c4',   # 6 files
    'simcol3d': '20b89c46a573fa93',   # 8 files
    'write_sequence': '845d3f99c58d530f',   # 8 files
}
_EPYC = {"drjit": "1.5.0", "libc": "glibc 2.36", "mitsuba": "3.9.1", "variant": "llvm_ad_rgb"}
PINNED_ON_STACK: list[tuple[dict, dict[str, str]]] = [
    ({**_EPYC, "cpu": ["avx2", "fma"]}, {
        'reference': '1378186b851c3e22',   # 10 files (two parts)
        'render_stomach': '8fc801d9a48e68b2',   # 9 files
        'render_stomach_random': '41d9139bc7373df9',   # 9 files
    }),
    ({**_EPYC, "cpu": ["avx512f", "avx2", "fma"], "llvm_cpu": "znver5"}, {
        'reference': '5b9f09406069d20b',   # 10 files (two parts)
        'render_stomach': 'f50dc2a962ffe490',   # 9 files
        'render_stomach_random': '1bbd1785f4723b28',   # 9 files
    }),
]
STACK_DEPENDENT = ("reference", "render_stomach", "render_stomach_random")
# Files compared as numbers, to pinned_output.POSE_ATOL (1e8 x the drift measured here), on
# every stack. C3VD's poses.txt was the one file of its import whose bytes differed between the
# two machines: OpenBLAS's kernel for the CPU
# (OPENBLAS_CORETYPE=Haswell here gives the AVX2 machine's bytes) moved one quaternion by
# 1.4e-17; every other file of it was the same.
NUMERIC = {"c3vd": ("poses.txt", [
    [0, -37.962644131381573, -18.698233876120565, 1.2397793804173081, 0.037468696364515774,
     -0.039368395027802448, 0.19085150432204731, 0.98011322282871494],
    [0.033333333333333333, -69.750923239165033, -6.5637499179763719, -37.377328417591954,
     0.031268058678613632, -0.15966942503888756, 0.10778229521241919, 0.98077059501851138],
    [0.066666666666666666, -21.96802064110355, -16.327769485719298, -9.4890046910746371,
     0.3733033963976955, 0.27112617175136916, -0.20146222745357786, 0.86403017547932615]])}


def pinned(name: str) -> str | None:
    """The digest pinned for `name` on this machine's stack (None: not pinned on it)."""
    if name not in STACK_DEPENDENT:
        return PINNED[name]
    here = render_stack()
    return next((pins[name] for stack, pins in PINNED_ON_STACK if made_on(stack, here) and name in pins), None)


@pytest.mark.parametrize("name", sorted(MAKERS))
def test_output_is_byte_identical_to_before_the_refactor(name, tmp_path):
    if pinned(name) is None:
        pytest.skip(f"{name} is pinned on {[stack for stack, pins in PINNED_ON_STACK if name in pins]}, "
                    f"this is {render_stack()}")
    seq = MAKERS[name](tmp_path)
    d = digest(seq, tmp_path)
    assert d and not any(Path(k).name.startswith(".") for k in d), d   # no marker, lock or litter
    # a render's meta.json says what made it; every other writer records its fingerprint
    records = sorted(str(p.relative_to(seq)) for p in Path(seq).rglob(MADE_BY_FILE))
    assert records == ([] if name.startswith("render") else
                       ["part_01/" + MADE_BY_FILE, "part_02/" + MADE_BY_FILE] if name == "reference" else
                       [MADE_BY_FILE])
    if name in NUMERIC:
        file, numbers = NUMERIC[name]
        np.testing.assert_allclose(np.loadtxt(seq / file), numbers, rtol=0, atol=POSE_ATOL)
        d.pop(file)
    assert combined(d) == pinned(name), d


if __name__ == "__main__":   # prints the digests to pin (run with the code whose output is pinned)
    import sys
    import tempfile
    sys.path.insert(0, str(Path(__file__).parent))
    for name, make in sorted(MAKERS.items()):
        with tempfile.TemporaryDirectory() as t:
            seq = make(Path(t))
            d = digest(seq, Path(t))
            if name in NUMERIC:
                print(f"    {name}'s {NUMERIC[name][0]}:\n{(seq / NUMERIC[name][0]).read_text()}")
                d.pop(NUMERIC[name][0])
            print(f"    {name!r}: {combined(d)!r},   # {len(d)} files")
