"""Geometry: normals, filters, RANSAC models, organized and Euclidean segmentation, ground filtering, ICP."""
