"""TF buffer. Oracles: chains composed by hand with 4x4 matrices, scipy's Rotation and Slerp, and the shared
TurtleBot 4 bag's static tree (decoded by rosbags)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from mks.errors import InputError
from mks.ros.tf import TfBuffer, matrix_to_quaternion, quaternion_to_matrix


def _T(q, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q).as_matrix()
    T[:3, 3] = t
    return T


@given(st.integers(0, 2**32 - 1))
def test_chain_through_common_ancestor_matches_hand_composition(seed):
    rng = np.random.default_rng(seed)
    # world -> a -> b -> c   and   world -> d -> e
    edges = [("world", "a"), ("a", "b"), ("b", "c"), ("world", "d"), ("d", "e")]
    tf, T = TfBuffer(), {}
    for parent, child in edges:
        q, t = Rotation.random(random_state=rng.integers(1 << 31)).as_quat(), rng.normal(size=3)
        tf.add("/" + parent, child, 0, t, q, static=True)
        T[(parent, child)] = _T(q, t)
    T_world_c = T[("world", "a")] @ T[("a", "b")] @ T[("b", "c")]
    T_world_e = T[("world", "d")] @ T[("d", "e")]
    assert np.allclose(tf.T_target_source("e", "c", 123), np.linalg.inv(T_world_e) @ T_world_c, atol=1e-9)
    assert np.allclose(tf.T_target_source("b", "c"), T[("b", "c")], atol=1e-12)
    assert np.allclose(tf.T_target_source("c", "a"), np.linalg.inv(T[("a", "b")] @ T[("b", "c")]), atol=1e-9)
    assert np.allclose(tf.T_target_source("/c", "c"), np.eye(4))
    many = tf.T_target_source_many("e", "c", [0, 5, 9])
    assert np.allclose(many, np.linalg.inv(T_world_e) @ T_world_c, atol=1e-9)


@given(st.integers(0, 2**32 - 1), st.floats(0, 1))
def test_interpolation_is_slerp_and_lerp(seed, a):
    rng = np.random.default_rng(seed)
    q = Rotation.random(3, random_state=rng.integers(1 << 31))
    t = rng.normal(size=(3, 3))
    stamps = np.array([0, 1_000_000_000, 3_000_000_000])
    tf = TfBuffer()
    for i in (2, 0, 1):  # out of order on purpose
        tf.add("odom", "base", int(stamps[i]), t[i], q[i].as_quat())
    tf.add("base", "laser", 0, (0.1, 0, 0.2), (0, 0, 0, 1), static=True)
    s = int(1_000_000_000 + a * 2_000_000_000)
    want = _T(Slerp(stamps * 1e-9, q)([s * 1e-9]).as_quat()[0],
              t[1] + (s - stamps[1]) / (stamps[2] - stamps[1]) * (t[2] - t[1])) @ _T([0, 0, 0, 1], [0.1, 0, 0.2])
    got = tf.T_target_source("odom", "laser", s)
    assert np.allclose(got, want, atol=1e-7)
    assert np.allclose(tf.T_target_source_many("odom", "laser", [s, s])[1], want, atol=1e-7)
    assert np.allclose(tf.T_target_source("laser", "odom", s), np.linalg.inv(want), atol=1e-7)


def test_errors_say_what_and_by_how_much():
    tf = TfBuffer()
    tf.add("odom", "base", 1_000_000_000, (0, 0, 0), (0, 0, 0, 1))
    tf.add("odom", "base", 2_000_000_000, (1, 0, 0), (0, 0, 0, 1))
    tf.add("map", "other", 0, (0, 0, 0), (0, 0, 0, 1), static=True)
    with pytest.raises(InputError, match=r"0\.500000 s after the last"):
        tf.T_target_source("odom", "base", 2_500_000_000)
    with pytest.raises(InputError, match=r"0\.250000 s before the first"):
        tf.T_target_source_many("odom", "base", [1_500_000_000, 750_000_000])
    with pytest.raises(InputError, match="not connected"):
        tf.T_target_source("base", "other", 1_500_000_000)
    with pytest.raises(InputError, match="unknown TF frame 'nowhere'"):
        tf.T_target_source("nowhere", "base")
    with pytest.raises(InputError, match="bad transform"):
        tf.add("a", "b", 0, (0, 0, 0), (0, 0, 0, 0))


def test_quaternion_matrix_round_trip(rng):
    for q in Rotation.random(50, random_state=1).as_quat():
        R = quaternion_to_matrix(q)
        assert np.allclose(R, Rotation.from_quat(q).as_matrix(), atol=1e-12)
        back = matrix_to_quaternion(R)
        assert np.allclose(back, q if q[3] >= 0 else -q, atol=1e-9)


def test_turtlebot_static_tree(shared_data):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from mks.ros.bag import open_bag

    path = Path(shared_data) / "bags" / "turtlebot4"
    with open_bag(path) as bag:
        tf = bag.tf()
    frames = tf.frames
    assert frames["rplidar_link"] == "base_link" and frames["base_link"] == "odom"
    assert sum(tf.is_static(c) for c in frames) == 35
    # hand composition from the raw /tf_static messages
    edges = {}
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if c.topic == "/tf_static"]
        for c, _, raw in reader.messages(connections=conns):
            for ts in reader.deserialize(raw, c.msgtype).transforms:
                r, tr = ts.transform.rotation, ts.transform.translation
                edges[ts.child_frame_id] = (ts.header.frame_id, _T([r.x, r.y, r.z, r.w], [tr.x, tr.y, tr.z]))
    chain = np.eye(4)
    frame = "oakd_lite_rgb_camera_optical_frame"
    while frame != "base_link":
        parent, T = edges[frame]
        chain = T @ chain
        frame = parent
    assert np.allclose(tf.T_target_source("base_link", "oakd_lite_rgb_camera_optical_frame"), chain, atol=1e-9)
    lo, hi = tf.time_range("base_link")
    mid = (lo + hi) // 2
    T = tf.T_target_source("odom", "rplidar_link", mid)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)


def _lerp_slerp(stamps, qs, ts, s):
    """Hand interpolation of one edge at stamp s: scipy's Slerp for the rotation, a lerp for the translation."""
    i = min(max(int(np.searchsorted(stamps, s)), 1), len(stamps) - 1)
    a = (s - stamps[i - 1]) / (stamps[i] - stamps[i - 1])
    q = Slerp(np.asarray(stamps, dtype=float), Rotation.from_quat(qs))([float(s)]).as_quat()[0]
    return _T(q, ts[i - 1] + a * (ts[i] - ts[i - 1]))


@given(st.integers(0, 2**32 - 1), st.floats(0, 1))
def test_mixed_static_and_moving_chains_on_both_sides_match_hand_composition(seed, a):
    """world -> s1 -> m1 -> s2 -> s3 -> src  and  world -> m2 -> s4 -> s5 -> tgt (s* static, m* moving): runs of
    static edges are composed in advance, and the result equals the 4x4 product of every edge."""
    rng = np.random.default_rng(seed)
    stamps = np.array([0, 2_000_000_000, 5_000_000_000])
    tf, T, moving = TfBuffer(), {}, {}
    for parent, child in [("world", "s1"), ("s1", "m1"), ("m1", "s2"), ("s2", "s3"), ("s3", "src"),
                          ("world", "m2"), ("m2", "s4"), ("s4", "s5"), ("s5", "tgt")]:
        if child.startswith("m"):
            qs = Rotation.random(3, random_state=rng.integers(1 << 31)).as_quat()
            ts = rng.normal(size=(3, 3))
            for k in range(3):
                tf.add(parent, child, int(stamps[k]), ts[k], qs[k])
            moving[child] = (qs, ts)
        else:
            q, t = Rotation.random(random_state=rng.integers(1 << 31)).as_quat(), rng.normal(size=3)
            tf.add(parent, child, 0, t, q, static=True)
            T[child] = _T(q, t)
    s = int(a * 5_000_000_000)
    m1, m2 = (_lerp_slerp(stamps, *moving[c], s) for c in ("m1", "m2"))
    T_world_src = T["s1"] @ m1 @ T["s2"] @ T["s3"] @ T["src"]
    T_world_tgt = m2 @ T["s4"] @ T["s5"] @ T["tgt"]
    want = np.linalg.inv(T_world_tgt) @ T_world_src
    for _ in range(2):  # the second lookup runs on the cached plan
        assert np.allclose(tf.T_target_source("tgt", "src", s), want, atol=1e-7)
    assert np.allclose(tf.T_target_source("src", "tgt", s), np.linalg.inv(want), atol=1e-7)
    assert np.allclose(tf.T_target_source_many("tgt", "src", [s])[0], want, atol=1e-7)
    # static only: s2 -> s3 -> src, and s4 -> s5 -> tgt seen from s5
    assert np.allclose(tf.T_target_source("s2", "src"), T["s3"] @ T["src"], atol=1e-9)
    assert np.allclose(tf.T_target_source("s5", "s4"), np.linalg.inv(T["s5"]), atol=1e-9)


def test_a_static_transform_sent_again_replaces_the_cached_plan():
    tf = TfBuffer()
    tf.add("base", "arm", 0, (1, 0, 0), (0, 0, 0, 1), static=True)
    tf.add("arm", "tool", 0, (0, 1, 0), (0, 0, 0, 1), static=True)
    first = tf.T_target_source("base", "tool")
    assert np.allclose(first[:3, 3], [1, 1, 0])
    first[0, 3] = 99.0  # a returned matrix is the caller's own
    tf.add("arm", "tool", 5, (0, 2, 0), (0, 0, 0, 1), static=True)
    assert np.allclose(tf.T_target_source("base", "tool")[:3, 3], [1, 2, 0])
