"""What real's options may be, without importing numpy, so the command line can offer them as
choices before any importer is loaded (the importers import them from here)."""

__all__ = [
    "CAM_PIXELS", "EXPORT_LAYOUTS", "SIMCOL3D_SCENE", "SFM_MAPPERS", "SFM_SCALES", "SFM_DEPTHS", "SFM_INSTALL_HINT",
    "SFM_INIT_MIN_TRI_ANGLE_DEG", "SFM_PEAK_THRESHOLD", "SFM_RPE_STRIDE",
]

CAM_PIXELS = ("corner", "centre")     # SimCol3D: the origin of cam.txt's cx, cy (real/simcol3d.py)
EXPORT_LAYOUTS = ("c3vd", "simcol3d", "scared", "tum", "colmap")   # real.exporters.LAYOUTS
SIMCOL3D_SCENE = "S1"                 # SimCol3D's trajectory name when exporting (Frames_S1, ...)

# endosim sfm (real/sfm.py, docs/sfm.md)
SFM_MAPPERS = ("incremental", "global")           # COLMAP's incremental mapper, GLOMAP's global one
SFM_SCALES = ("gt", "relative")                   # --scale; --scale-mm MM is the third way
SFM_DEPTHS = ("sparse", "dense")                  # --depth: the SfM points, or MVS -> TSDF mesh -> ray cast
SFM_INSTALL_HINT = "pip install 'endosim[sfm]' (pycolmap; see constraints.txt for the tested version)"
SFM_INIT_MIN_TRI_ANGLE_DEG = 2.0                  # COLMAP's 16 finds no initial pair (docs/sfm.md)
SFM_PEAK_THRESHOLD = 0.02 / 3                     # COLMAP's SIFT peak threshold (0.02 / octave resolution)
SFM_RPE_STRIDE = 14                               # the converge and medium presets' stride (train/trainer.py)
