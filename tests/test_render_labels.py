"""The demo picture's labels: none overlaps another, in either view, however close their objects are."""
from __future__ import annotations

import numpy as np


def test_labels_of_close_objects_do_not_overlap(tmp_path, rng):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mks.apps import render

    captured = []
    original = render.place_labels

    def spy(ax, anchors, texts, **kw):
        artists = original(ax, anchors, texts, **kw)
        captured.append((ax.figure, artists))
        return artists

    render.place_labels = spy
    close = plt.close
    plt.close = lambda fig=None: None  # keep the figure to measure its labels
    try:
        pts = rng.normal(scale=0.3, size=(3000, 3))
        labels = rng.integers(-1, 4, 3000)
        centres = [np.array([0.0, 0.0, 0.1]), np.array([0.01, 0.005, 0.1]), np.array([0.0, 0.02, 0.12]),
                   np.array([0.3, 0.3, 0.1])]
        render.render_scene(pts, labels, tmp_path / "s.png",
                            annotations=list(zip(centres, ["box", "debris", "drill", "valve"])))
    finally:
        render.place_labels = original
        plt.close = close
    assert len(captured) == 2  # the perspective and the top view
    for fig, artists in captured:
        fig.canvas.draw()
        boxes = [a.get_bbox_patch().get_window_extent() for a in artists]  # the label boxes, not the leaders
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                assert not boxes[i].overlaps(boxes[j]), (artists[i].get_text(), artists[j].get_text())
        assert all(a.get_bbox_patch() is not None and a.get_zorder() >= 20 for a in artists)
    plt.close("all")
    assert (tmp_path / "s.png").stat().st_size > 10_000
