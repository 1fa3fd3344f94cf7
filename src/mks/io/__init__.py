"""File I/O: point clouds (PCD, PLY), meshes, the frame's own NPZ, CSV/TSV feature tables."""
