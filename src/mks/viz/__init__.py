"""Seeing results: rerun recordings (optional extra ``mks[viz]``) and headless PNG pictures (matplotlib).

:mod:`mks.viz.scene` holds what both draw (colours per point, detection boxes, the up axis of a frame),
:mod:`mks.viz.rrd` writes ``.rrd`` recordings for the rerun viewer, :mod:`mks.viz.png` draws PNG files.
"""
