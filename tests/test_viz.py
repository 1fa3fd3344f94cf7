"""``mks view``: rerun recordings (when rerun-sdk is installed) and headless PNG pictures with the right up axis."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import mks.io
from mks import Frame
from mks.cli import main
from mks.errors import InputError
from mks.viz.scene import boxes_from_detections, categorical, point_colors, up_vector, view_rotation

DATA = Path(__file__).parent / "data" / "pcl"


def test_up_axis_of_a_kinect_frame_is_minus_y_and_of_a_body_frame_z():
    kinect = mks.io.read(DATA / "milk_cartoon_all_small_clorox.pcd")
    np.testing.assert_array_equal(up_vector(kinect), [0, 1, 0] * np.array(-1.0))
    body = Frame.from_numpy(np.zeros((3, 3)), frame_id="base_link")
    np.testing.assert_array_equal(up_vector(body), [0, 0, 1])
    np.testing.assert_array_equal(up_vector(body, "-x"), [-1, 0, 0])
    with pytest.raises(InputError, match="up=.w.: expected"):
        up_vector(body, "w")


def test_up_axis_follows_the_sensor_pose():
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # sensor y axis along frame -z
    f = Frame.from_numpy(np.zeros((4, 3)), shape=(2, 2), T_frame_sensor=T)
    np.testing.assert_allclose(up_vector(f), [0, 0, 1])


def test_the_table_of_the_kinect_scene_is_horizontal_in_the_view():
    """Oracle: the scene's dominant plane (the table) has its normal along the view's vertical after turning."""
    f = mks.io.read(DATA / "milk_cartoon_all_small_clorox.pcd")
    P = f.xyz[f.finite_mask()].astype(np.float64) @ view_rotation(up_vector(f)).T
    near = P[np.abs(P[:, 2] - np.median(P[:, 2])) < 0.05]  # most points lie on the table
    normal = np.linalg.svd(near - near.mean(axis=0), full_matrices=False)[2][-1]
    assert abs(normal[2]) > 0.8


def test_categorical_colours_are_one_per_value_and_grey_for_unassigned():
    c = categorical(np.array([3, -1, 3, 7]))
    assert (c[0] == c[2]).all() and not (c[0] == c[3]).all()
    assert c[1].tolist() == [184, 184, 184]


def test_colour_by_names_a_missing_field():
    with pytest.raises(InputError, match="no field 'segment'"):
        point_colors(Frame.from_numpy(np.zeros((2, 3))), "segment")


def test_boxes_from_a_detection_report_use_the_model_extent():
    T = np.eye(4)
    T[:3, 3] = [1, 2, 3]
    model = np.array([[0, 0, 0], [0.2, 0.1, 0.4]])
    [box] = boxes_from_detections({"instances": [{"T_scene_model": T.tolist(), "score": 0.5}]}, model, name="milk")
    np.testing.assert_allclose(box.corners().min(axis=0), [1, 2, 3])
    np.testing.assert_allclose(box.corners().max(axis=0), [1.2, 2.1, 3.4])
    assert box.label == "milk 0 (score 0.5)"


def test_view_png_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "v.png"
    assert main(["view", str(DATA / "bun0.pcd"), "--png", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["view", str(DATA / "bun0.pcd"), "--png", str(out)]) == 2
    assert "--force" in capsys.readouterr().err


def test_view_png_with_detection_boxes(tmp_path):
    report = tmp_path / "det.json"
    report.write_text(json.dumps({"instances": [{"T_scene_model": np.eye(4).tolist(), "score": 0.9}]}))
    out = tmp_path / "v.png"
    assert main(["view", str(DATA / "milk.pcd"), "--detections", str(report), "--model", str(DATA / "milk.pcd"),
                 "--png", str(out), "--color-by", "z"]) == 0
    assert out.stat().st_size > 10_000


def _entities(path):
    import rerun.chunk as chunk

    out = {}
    for c in chunk.RrdReader(str(path)).stream():
        out[c.entity_path] = out.get(c.entity_path, 0) + c.num_rows
    return out


def test_view_rrd_holds_points_boxes_and_sensor_pose(tmp_path):
    pytest.importorskip("rerun")
    report = tmp_path / "det.json"
    report.write_text(json.dumps({"instances": [{"T_scene_model": np.eye(4).tolist(), "score": 0.9}]}))
    seg = tmp_path / "seg.pcd"
    f = mks.io.read(DATA / "bun0.pcd")
    mks.io.write(f.with_fields({"segment": (np.arange(f.n) % 3).astype(np.int32)}), seg)
    out = tmp_path / "v.rrd"
    assert main(["view", str(seg), "--color-by", "segment", "--detections", str(report), "--rrd", str(out)]) == 0
    ents = _entities(out)
    assert "/world/seg/points" in ents and "/world/seg/sensor/axes" in ents
    assert "/world/detections/0/box" in ents and "/world/detections/0/axes" in ents


def test_view_needs_an_output(capsys):
    assert main(["view", str(DATA / "bun0.pcd")]) == 2
    assert "--rrd OUT.rrd" in capsys.readouterr().err


def test_view_names_its_options_in_errors(capsys):
    assert main(["view", str(DATA / "bun0.pcd"), "--png", "/tmp/never-written.png", "--color-by", "segment"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mks: error: ") and "bun0.pcd: --color-by 'segment': the frame has no field" in err
