"""Conversions between frames and other libraries' point clouds (each behind its optional extra)."""
