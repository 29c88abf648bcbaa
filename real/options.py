"""What real's options may be, without importing numpy, so the command line can offer them as
choices before any importer is loaded (the importers import them from here)."""

CAM_PIXELS = ("corner", "centre")     # SimCol3D: the origin of cam.txt's cx, cy (real/simcol3d.py)
EXPORT_LAYOUTS = ("c3vd", "simcol3d", "scared", "tum", "colmap")   # real.exporters.LAYOUTS
SIMCOL3D_SCENE = "S1"                 # SimCol3D's trajectory name when exporting (Frames_S1, ...)
