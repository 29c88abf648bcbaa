"""Real data into sequence format v1: COLMAP reconstructions and public endoscopy datasets.

Imports endosim.format and sim (for rendering reference depth from a mesh); never torch.
"""
