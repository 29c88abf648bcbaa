"""What real's options may be, without importing numpy, so the command line can offer them as
choices before any importer is loaded (the importers import them from here)."""

CAM_PIXELS = ("corner", "centre")     # SimCol3D: the origin of cam.txt's cx, cy (real/simcol3d.py)
