"""The transport of distributed sensing over Eclipse Zenoh: key names, the wire format and sessions.

This layer sits between :mod:`mks.ros` and the kernel. A *station* (:mod:`mks.sensors.station`) runs a kernel over
part of a spec and publishes each frame of its sensors on the key ``mks/<station>/<sensor>`` (:mod:`mks.net.keys`):
the payload is a ROS 2 CDR ``sensor_msgs/msg/PointCloud2`` and the attachment a small JSON header
(:mod:`mks.net.codec`). A kernel elsewhere reads them through the ``zenoh`` physical driver
(:mod:`mks.sensors.drivers.zenoh`). Sessions open with loopback-only, no-multicast defaults (:mod:`mks.net.session`).

Zenoh is imported only when a session is opened, so importing this package stays cheap.
"""
from __future__ import annotations

from mks.net.codec import (
    DEFAULT_MAX_PAYLOAD,
    AttachmentError,
    Header,
    PayloadTooLarge,
    decode_frame,
    decode_header,
    decode_payload,
    decode_request,
    encode_frame,
    encode_frame_parts,
    encode_request,
    payload_limit,
)
from mks.net.keys import acquire_key, alive_key, frame_key, split_key
from mks.net.session import SessionSettings, acquire_session, make_config, open_session, release_session

__all__ = [
    "DEFAULT_MAX_PAYLOAD", "AttachmentError", "Header", "PayloadTooLarge", "decode_frame", "decode_header",
    "decode_payload", "decode_request", "encode_frame", "encode_frame_parts", "encode_request", "payload_limit",
    "acquire_key", "alive_key", "frame_key", "split_key", "SessionSettings", "make_config", "open_session",
    "acquire_session", "release_session",
]
