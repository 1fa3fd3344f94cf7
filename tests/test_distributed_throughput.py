"""10 Hz of 300k-point frames for 10 s over loopback: reliable QoS loses none, and every ``seq`` is seen.

Oracle: the station's own count of the frames it published (printed when it stops) against the sequence numbers
the subscriber received; the first frame decodes to the 300k points of the file the station serves.
"""
from __future__ import annotations

import json
import re
import time

import pytest

from _stations import StationProcess, client, cloud, free_port, wait_token, write_station_spec
from mks.io import read
from mks.net import decode_frame

N_POINTS = 300_000
RATE = 10.0
SECONDS = 10.0


@pytest.mark.slow
def test_10_hz_of_300k_point_frames_for_10_s_loses_no_frame(tmp_path):
    spec = write_station_spec(tmp_path, {"lidar": (cloud(N_POINTS, seed=9), RATE)}, name="big")
    port = free_port()
    st = StationProcess([str(spec), "--name", "bulk", "--listen", f"tcp/127.0.0.1:{port}"], tmp_path / "s.log")
    try:
        session = client(port)
        try:
            wait_token(session, "mks/bulk/lidar/alive", proc=st)
            seqs, sizes, first = [], [], []

            def on_frame(sample):
                att = sample.attachment.to_bytes()
                seqs.append(json.loads(att)["seq"])
                sizes.append(len(sample.payload))
                if not first:
                    first.append((sample.payload.to_bytes(), att))

            sub = session.declare_subscriber("mks/bulk/lidar", on_frame)
            time.sleep(SECONDS)
            assert st.terminate() == 0
            time.sleep(0.5)  # the last frames in flight
            sub.undeclare()
        finally:
            session.close()
        published = int(re.search(r"stopped after (\d+) frame", st.output()).group(1))
        assert seqs, st.output()
        # Every frame from the first one received to the last one published, in order: none lost.
        assert seqs == list(range(seqs[0], published)), (seqs[:5], seqs[-5:], published)
        assert len(seqs) >= 0.5 * RATE * SECONDS, f"only {len(seqs)} frames in {SECONDS} s"
        frame, header = decode_frame(*first[0])
        assert frame.n == N_POINTS and header.points == N_POINTS
        assert frame.xyz.tobytes() == read(tmp_path / "lidar.npz").xyz.tobytes()
        assert min(sizes) == max(sizes) > 16 * N_POINTS
    finally:
        st.stop()
