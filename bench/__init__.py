"""Benchmarks of mks against its peer libraries; run ``python -m bench NAME``."""
