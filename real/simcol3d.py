"""SimCol3D -> sequence format v1 (a converted copy; the source folder is only read).

SimCol3D (Rau et al., "SimCol3D - 3D reconstruction during colonoscopy challenge", MICCAI 2022
EndoVis; data at https://rdr.ucl.ac.uk/articles/dataset/Simcol3D_-_3D_Reconstruction_during_Colonoscopy_Challenge_Dataset/24077763,
code at github.com/anitarau/simcol): synthetic colonoscopy rendered in Unity from CT colons.
One anatomy is a folder (e.g. ``SyntheticColon_I``) holding::

    cam.txt                              intrinsics: 9 numbers on one line, "fx 0 fy 0 cx cy 0 0 1"
                                         (NOT the 3x3 K row by row: see "cam.txt" below)
    SavedPosition_<scene>.txt            per frame "x y z": camera position, Unity world, cm
    SavedRotationQuaternion_<scene>.txt  per frame "x y z w": camera rotation, Unity world
    Frames_<scene>/FrameBuffer_NNNN.png  colour (RGBA), 475 x 475
    Frames_<scene>/Depth_NNNN.png        16-bit depth, cm = v / 255 / 256 * 20

Sources of each rule: the layout from the dataset's loader
(bimodal_camera_pose/datasets/sequence_folders_quat.py: ``R.from_quat`` i.e. x y z w order, "in
cm"); the depth scale from the challenge's evaluation (evaluation/eval_synthetic_depth.py:
``/255/256`` "please use this to load ground truth", ``* 20`` "to get centimeters"), so mm =
v / 65280 * 200 (the training loader divides by 65000 instead, 0.4% apart; the evaluation, which
scores the challenge, is followed); the handedness change from the same files
(``TM = diag(1, -1, 1, 1)``, ``Pi_left = TM @ Pi @ TM`` "Translate between left and right handed
systems"), derived here from first principles:

Handedness. Unity's world is left-handed with y up; a camera's local frame is x right, y up,
z forward (the view direction); ``transform.rotation`` (the saved quaternion) and
``transform.position`` map camera-local points to the world: X_uw = R_u X_uc + t_u. Let
S = diag(1, -1, 1), a reflection (S = S^-1, det S = -1).
- Camera: OpenCV's frame is x right, y DOWN, z forward, so X_uc = S X_c.
- World: flipping y makes Unity's left-handed world a right-handed one: X_w = S X_uw
  (the choice of the dataset's own code; any reflection would do, this one keeps z and x).
Then X_w = S R_u S X_c + S t_u, so P_world_cam = [[S R_u S, S t_u], [0, 1]] = T P_u T with
T = diag(1, -1, 1, 1). S R_u S has det (+1)(-1)(-1) = +1: a proper rotation, as it must be
(a quaternion gives the same matrix in either handedness; only the axes it acts on are
mirrored). Positions and depths are scaled cm -> mm (x 10).

Depth range. The challenge's evaluation loads ground truth as ``v / 255 / 256`` (1.0 = 20 cm),
warns about predictions beyond 20 cm and clips predictions to [0, 1], but uses every ground-truth
pixel as it is, the top code 65535 (200.8 mm) included; neither its code nor its README says
that Unity clamps far surfaces there. So 65535 is kept as a depth here (C3VD, whose renderer
does clamp at 100 mm and whose loader drops that code, is converted differently); meta.json's
"conversions" records this. A user who knows a clamp can mask ``depth >= 200.78`` afterwards.

cam.txt. The real file is one 41-byte line without a newline, ``227.60416 0 227.60416 0 237.5
237.5 0 0 1``, read as fx = value 1, fy = value 3, cx = value 5, cy = value 6; a true row-major
3x3 K is read too. The evidence (depth consistency of the dataset's own frames, which overrules
the dataset's loader) and the rule deciding the layout are in the comment above ``cam_layout``.

Pixels. Unity renders a symmetric frustum, so the principal point is the image centre; cam.txt
gives cx = cy = 237.5 = W / 2 for 475 px (and fx = 227.60416 = 237.5 * 23 / 24, a half-width
over tan(fov / 2)): coordinates measured from the image's top-left CORNER. In the OpenCV
convention (centre of pixel (u, v) at (u, v)) that centre is (W - 1) / 2 = 237, so by default
cx, cy are shifted by -0.5 (``cam_pixels="corner"``: 237.5 -> 237.0, still right with the
corrected reading: it is (W - 1) / 2 exactly); ``cam_pixels="centre"`` takes cam.txt as OpenCV
pixels unchanged (as the dataset's own warping code does). The frames cannot tell the two apart
(0.32 mm either way, see above); "corner" is kept because it is the centred camera's value.

Depth codes. The real Depth_NNNN.png hold multiples of 256 only, up to 65280 (= 255 * 256): 8-bit
values stored in 16 bits, so depth comes in steps of 200 / 255 = 0.78 mm up to exactly 200 mm;
65535 does not occur in them (kept as a depth if it ever does, see "Depth range").

Quaternions. Consecutive lines of SavedRotationQuaternion_*.txt can flip sign (q and -q are the
same rotation). Each line is converted to a matrix on its own, so a flip changes nothing here;
anything that interpolates or averages these quaternions must first align their signs. Values
are printed like ``1.905216E-05``, which Python's float() reads.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from endosim import lens as lenses
from endosim.rotations import quat_to_rotation
from real.adapters import (
    DatasetError,
    output_size,
    paired_frames,
    read_number_rows,
    read_rgb8,
    read_text,
    read_u16,
    resize_frame,
    versions,
    write_converted,
)
from real.options import CAM_PIXELS

__all__ = [
    "CAM_FILE", "CM_TO_MM", "DEPTH_MM_PER_CODE", "FLIP", "unity_to_opencv", "SIMCOL_PAIRS", "ROW_MAJOR", "cam_layout",
    "read_cam", "import_simcol3d",
]

CAM_FILE = "cam.txt"
CM_TO_MM = 10.0
DEPTH_MM_PER_CODE = 20.0 * CM_TO_MM / (255 * 256)   # eval_synthetic_depth.py: v / 255 / 256 * 20 cm
FLIP = np.diag([1.0, -1.0, 1.0, 1.0])              # T of the module docstring
# The top code, 65535 (200.8 mm), stays a depth: nothing in the dataset's code says it saturates
# (unlike C3VD's clamp, which its loader drops). See the module docstring, "Depth range".
SATURATION_NOTE = ("depth: the top code v = 65535 (200.8 mm) is kept as a valid depth: the dataset's "
                   "code does not treat it as saturated (eval_synthetic_depth.py scores every ground-truth "
                   "pixel); only v = 0 (0 mm) means no depth")


def unity_to_opencv(positions_cm: np.ndarray, quats_xyzw: np.ndarray) -> np.ndarray:
    """Unity camera positions (N, 3) cm and rotations (N, 4) x y z w -> (N, 4, 4) OpenCV camera-to-world, mm."""
    P = np.tile(np.eye(4), (len(positions_cm), 1, 1))
    P[:, :3, :3] = quat_to_rotation(quats_xyzw)   # Hamilton, x y z w: scipy's from_quat order
    P[:, :3, 3] = positions_cm * CM_TO_MM
    return FLIP @ P @ FLIP


# cam.txt layouts. SimCol3D's real file (SyntheticColon_I, 475 x 475 frames) is ONE line of 41
# bytes, no newline: "227.60416 0 227.60416 0 237.5 237.5 0 0 1". Its nine values are not the 3x3 K
# row by row although the dataset's loader reads them so (sequence_folders_quat.py:
# np.genfromtxt(cam.txt).reshape((3, 3)) -> fx 227.604, fy 237.5, cx 227.604, cy 237.5). The frames,
# which are the data, overrule that loader. Back-projecting frame 0's depth of SyntheticColon_I and
# comparing with frames 9, 6 and 3 through the dataset's poses (endosim/consistency.py), the median
# depth disagreement is
#   0.50 mm  with the loader's row-major reading (fx 227.604, fy 237.5, cx 227.604, cy 237.5),
#   0.51 mm  with the same reading and cx, cy shifted by -0.5,
#   0.32 mm  with fx = fy = 227.604 and cx = cy = 237.5 (or 237.0: the data cannot tell them apart);
# and a focal sweep with the centre at 237.5 gives 0.339 mm at 220, 0.3225 at 227.6, 0.342 at 235
# and 0.354 at 237.5: the minimum is at value 1 = value 3. So the file is read as fx = value 1,
# fy = value 3, cx = value 5, cy = value 6 (values 2, 4, 7, 8 are 0 and value 9 is 1). Both
# values of each pair are equal in this file, so it cannot tell which of a pair is x and which
# is y; fx = value 1 and cx = value 5 is a choice that changes nothing here.
#
# The rule deciding the layout (read_cam): values 2, 4, 7, 8 zero, value 9 one, value 1 = value 3
# and value 5 = value 6 -> SIMCOL_PAIRS. Otherwise, a proper row-major K (zeros below the
# diagonal, last row 0 0 1) -> ROW_MAJOR. A file matching both is read as SIMCOL_PAIRS: as a
# row-major K it would be a camera whose focal lengths equal its principal-point coordinates
# (fx = cx, fy = cy), and when all four are equal the two readings give the same K.
SIMCOL_PAIRS = "simcol-pairs"   # fx = v1, fy = v3, cx = v5, cy = v6
ROW_MAJOR = "row-major"         # [[fx, s, cx], [0, fy, cy], [0, 0, 1]] row by row
FOCAL_RATIO_RANGE = (0.5, 2.0)  # fx / fy outside this is no camera a cam.txt describes


def cam_layout(values: list[float]) -> str | None:
    """Which layout nine cam.txt values have (see the comment above), or None for neither."""
    v = values
    zeros_and_one = v[1] == 0 and v[3] == 0 and v[6] == 0 and v[7] == 0 and v[8] == 1
    if zeros_and_one and v[0] == v[2] and v[4] == v[5]:
        return SIMCOL_PAIRS
    if v[3] == 0 and v[6] == 0 and v[7] == 0 and v[8] == 1:
        return ROW_MAJOR
    return None


def read_cam(path: Path, cam_pixels: str, size: tuple[int, int]) -> tuple[np.ndarray, str]:
    """cam.txt -> (K (3, 3) in OpenCV pixels, layout) for frames of ``size`` (W, H).

    Refused with one line naming the file: not nine numbers, neither layout, fx or fy not
    positive, fx / fy outside 0.5-2, or a principal point outside the image.
    """
    if cam_pixels not in CAM_PIXELS:
        raise DatasetError(f"cam_pixels must be 'corner' or 'centre', got {cam_pixels!r}")
    tokens = read_text(path, "missing (SimCol3D keeps the intrinsics next to the Frames_* folders)").split()
    if len(tokens) != 9:
        raise DatasetError(f"{path}: expected 9 numbers, got {len(tokens)}")
    try:
        v = [float(t) for t in tokens]
    except ValueError:
        raise DatasetError(f"{path}: not a number among {tokens}") from None
    if not np.isfinite(v).all():
        raise DatasetError(f"{path}: non-finite value among {tokens}")
    layout = cam_layout(v)
    if layout == SIMCOL_PAIRS:
        K = np.array([[v[0], 0.0, v[4]], [0.0, v[2], v[5]], [0.0, 0.0, 1.0]])
    elif layout == ROW_MAJOR:
        K = np.array(v).reshape(3, 3)
    else:
        raise DatasetError(f"{path}: neither SimCol3D's 'fx 0 fy 0 cx cy 0 0 1' nor a row-major "
                           f"[[fx,s,cx],[0,fy,cy],[0,0,1]]: {' '.join(tokens)}")
    fx, fy = K[0, 0], K[1, 1]
    if not (fx > 0 and fy > 0 and FOCAL_RATIO_RANGE[0] <= fx / fy <= FOCAL_RATIO_RANGE[1]):
        raise DatasetError(f"{path}: read as {layout}, fx = {fx:g} and fy = {fy:g} are not a camera "
                           f"(both > 0, fx / fy within {FOCAL_RATIO_RANGE[0]}-{FOCAL_RATIO_RANGE[1]})")
    if cam_pixels == "corner":
        K[0, 2] -= 0.5
        K[1, 2] -= 0.5
    w, h = size
    cx, cy = K[0, 2], K[1, 2]
    if not (-0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5):
        raise DatasetError(f"{path}: read as {layout}, the principal point ({cx:g}, {cy:g}) (OpenCV pixels, "
                           f"cam_pixels={cam_pixels}) is outside the {w}x{h} image")
    return K, layout


def _locate(src: Path, scene: str | None) -> tuple[Path, Path, str]:
    """(anatomy folder, frames folder, scene name) from a Frames_<scene> folder or an anatomy folder."""
    if not src.is_dir():
        raise DatasetError(f"{src}: no such folder")
    if src.name.startswith("Frames_") and scene in (None, src.name[len("Frames_"):]):
        return src.parent, src, src.name[len("Frames_"):]
    if scene is None:
        found = sorted(p.name[len("Frames_"):] for p in src.iterdir() if p.is_dir() and p.name.startswith("Frames_"))
        if len(found) != 1:
            what = f"several ({', '.join(found)})" if found else "none"
            raise DatasetError(f"{src}: expected one Frames_<scene> folder, found {what}; pass the "
                               "Frames_<scene> folder itself or --scene")
        scene = found[0]
    frames = src / f"Frames_{scene}"
    if not frames.is_dir():
        raise DatasetError(f"{frames}: no such folder")
    return src, frames, scene


def import_simcol3d(src: str | Path, out: str | Path, *, scene: str | None = None,
                    size: tuple[int, int] | None = None, fps: float = 30.0, cam_pixels: str = "corner",
                    overwrite: bool = False, progress: bool = True) -> Path:
    """Convert one SimCol3D trajectory into the sequence ``out``; returns ``out``.

    ``src`` is a ``Frames_<scene>`` folder, or the anatomy folder holding it (then ``scene``, e.g.
    "S1", picks it when there are several). ``size`` (W, H) resizes (K follows the pixel-centre
    rule, depth nearest). ``fps`` is not in the dataset's files: 30 is assumed. ``cam_pixels``:
    see the module docstring.
    """
    root, frames_dir, scene = _locate(Path(src), scene)
    out = Path(out)
    cam = root / CAM_FILE
    if not cam.is_file() and (frames_dir / CAM_FILE).is_file():   # a copy kept beside the frames
        cam = frames_dir / CAM_FILE
    n, colors, depths = paired_frames(frames_dir, "FrameBuffer_{}.png", "Depth_{}.png")

    pos_path = root / f"SavedPosition_{scene}.txt"
    rot_path = root / f"SavedRotationQuaternion_{scene}.txt"
    positions = read_number_rows(pos_path, 3)
    quats = read_number_rows(rot_path, 4)
    for path, rows in ((pos_path, positions), (rot_path, quats)):
        if len(rows) != n:
            raise DatasetError(f"{path}: has {len(rows)} lines but {frames_dir} has {n} frames")
    norms = np.linalg.norm(quats, axis=1)
    if (np.abs(norms - 1) > 1e-3).any():
        k = int(np.flatnonzero(np.abs(norms - 1) > 1e-3)[0])
        raise DatasetError(f"{rot_path}: line {k + 1}: quaternion norm {norms[k]:.6g} is not 1")
    poses = unity_to_opencv(positions, quats)

    first = read_rgb8(colors[0])
    src_size = (first.shape[1], first.shape[0])
    K_src, layout = read_cam(cam, cam_pixels, src_size)
    out_size = output_size(size, src_size, colors[0])
    K = lenses.resize_intrinsics(K_src, src_size, out_size)

    def frame(i: int) -> tuple[np.ndarray, np.ndarray]:
        rgb = read_rgb8(colors[i])
        if (rgb.shape[1], rgb.shape[0]) != src_size:
            raise DatasetError(f"{colors[i]}: expected size {src_size[0]}x{src_size[1]} like frame 0, "
                               f"got {rgb.shape[1]}x{rgb.shape[0]}")
        code = read_u16(depths[i], (src_size[1], src_size[0]))
        depth = (code.astype(np.float64) * DEPTH_MM_PER_CODE).astype(np.float32)
        return resize_frame(rgb, depth, out_size)

    conversions = [
        "poses: Unity left-handed (camera x right, y up, z forward; world y up) -> OpenCV right-handed: "
        "P = T [R(q) | t] T with T = diag(1, -1, 1, 1) (as the dataset's loader); q read as x y z w",
        "positions cm -> mm (x 10)",
        "depth: mm = v / 65280 * 200 (v / 255 / 256 * 20 cm, as the challenge's evaluation)",
        SATURATION_NOTE,
        "colour: PNG decoded in RGB order, alpha dropped",
        f"K: cam.txt read as {layout} ("
        + ("fx = value 1, fy = value 3, cx = value 5, cy = value 6: the reading the dataset's frames agree with"
           if layout == SIMCOL_PAIRS else "the 3x3 K row by row") + ")",
        "K: cam.txt cx, cy shifted by -0.5 (image-corner origin -> OpenCV pixel centres)"
        if cam_pixels == "corner" else "K: cam.txt taken as OpenCV pixels unchanged",
    ]
    if out_size != src_size:
        conversions.append(f"frames resized to {out_size[0]}x{out_size[1]}: colour area-averaged, depth nearest "
                           "pixel centre; K scaled with u' = s (u + 0.5) - 0.5")
    fingerprint = {"importer": "simcol3d", "source": str(frames_dir.resolve()), "size": list(out_size),
                   "fps": fps, "cam_pixels": cam_pixels}
    source = {"dataset": "SimCol3D (Rau et al., MICCAI 2022 EndoVis challenge; github.com/anitarau/simcol)",
              "adapter": "real.simcol3d.import_simcol3d", "source_folder": str(frames_dir.resolve()),
              "sequence": scene, "conversions": conversions,
              "intrinsics": {"origin": f"dataset ({cam})", "model": "pinhole",
                             "cam_txt_pixels": cam_pixels, "cam_txt_layout": layout,
                             "K_source_opencv": K_src.tolist(),
                             "at_size": list(src_size)},
              "fps_origin": "assumed (the dataset files carry no timestamps)", "versions": versions()}
    light = {"mode": "unknown", "description": "Unity rendering; the light setup is not in the dataset's files"}
    return write_converted(out, fingerprint=fingerprint, n=n, frame=frame, K=K, poses=poses, fps=fps,
                           light=light, source=source, overwrite=overwrite, progress=progress,
                           desc=f"import {scene}")
