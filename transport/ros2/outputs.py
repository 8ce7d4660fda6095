"""The fused pose as ROS 2 messages (CDR): nav_msgs/Odometry and
geometry_msgs/PoseWithCovarianceStamped of base_link in map, and sensor_msgs/NavSatFix of the
fused position when the map is tied to WGS84; with rmw_zenoh's attachment for its keys."""

from __future__ import annotations

import hashlib
import struct
import time

import numpy as np
import zenoh
from scipy.spatial.transform import Rotation

from transport.ros2.messages import key_of, liveliness_tokens, ros_header, typestore
from transport.wire.schema import PoseMsg

OUTPUT_TYPES = {
    "odometry": "nav_msgs/msg/Odometry",
    "pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "fix": "sensor_msgs/msg/NavSatFix",
}
UNKNOWN_TWIST_VARIANCE = 1e4  # the pose message carries no velocity covariance: "not known"


def encode_output(pose: PoseMsg, kind: str) -> bytes | None:
    """`pose` as CDR of `kind`'s type; None for a fix while the map is not georeferenced."""
    message = _BUILDERS[kind](pose)
    return (
        None if message is None else bytes(typestore().serialize_cdr(message, OUTPUT_TYPES[kind]))
    )


class RosPublishers:
    """The configured `ros2.outputs`, each a Zenoh publisher on its topic's key; under
    rmw_zenoh's convention each message carries its attachment (a sequence number per
    publisher from 1, the time it was sent, the publisher's gid)."""

    def __init__(self, session: zenoh.Session, config) -> None:
        self.rmw = config.ros2.keys == "rmw_zenoh"
        self.publishers = []
        self.tokens = []  # rmw_zenoh's liveliness tokens: the daemon as a ROS 2 node
        if self.rmw:
            outputs = {t: OUTPUT_TYPES[kind] for t, kind in config.ros2.outputs.items()}
            self.tokens = [
                session.liveliness().declare_token(token)
                for token in liveliness_tokens(config, str(session.info.zid()), outputs)
            ]
        for topic, kind in config.ros2.outputs.items():
            key = key_of(config, topic, OUTPUT_TYPES[kind])
            gid = hashlib.sha256(f"{session.info.zid()}/{key}".encode()).digest()[:16]
            publisher = session.declare_publisher(key, encoding=zenoh.Encoding("application/cdr"))
            self.publishers.append([publisher, kind, gid, 0])

    def put(self, pose: PoseMsg) -> None:
        for entry in self.publishers:
            publisher, kind, gid, sequence = entry
            payload = encode_output(pose, kind)
            if payload is None:
                continue
            entry[3] = sequence + 1
            attachment = rmw_attachment(entry[3], time.time_ns(), gid) if self.rmw else None
            publisher.put(payload, attachment=attachment)


def rmw_attachment(sequence: int, stamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's attachment (0.6+, Jazzy): sequence number and source timestamp (ns since
    epoch) as little-endian int64, then the 16-byte publisher gid after its length (LEB128, one
    byte), as zenoh-ext serializes them."""
    return struct.pack("<qqB", sequence, stamp_ns, len(gid)) + gid


def _types():
    return typestore().types


def _pose_with_covariance(pose: PoseMsg):
    types = _types()
    x, y, z, w = pose.quaternion_xyzw
    ros_pose = types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](*pose.position),
        orientation=types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
    )
    # Ours and ROS's: x y z rx ry rz, about the map's axes.
    covariance = np.asarray(pose.covariance, dtype=float).ravel()
    return types["geometry_msgs/msg/PoseWithCovariance"](pose=ros_pose, covariance=covariance)


def _odometry(pose: PoseMsg):
    """The twist is in base_link: the map velocity turned into it."""
    types = _types()
    vector = types["geometry_msgs/msg/Vector3"]
    body = Rotation.from_quat(pose.quaternion_xyzw).inv().apply(pose.velocity)
    twist = types["geometry_msgs/msg/Twist"](linear=vector(*body), angular=vector(0.0, 0.0, 0.0))
    twist_covariance = np.eye(6).ravel() * UNKNOWN_TWIST_VARIANCE
    return types["nav_msgs/msg/Odometry"](
        header=ros_header(pose.stamp, "map"),
        child_frame_id="base_link",
        pose=_pose_with_covariance(pose),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](
            twist=twist, covariance=twist_covariance
        ),
    )


def _pose(pose: PoseMsg):
    return _types()["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=ros_header(pose.stamp, "map"), pose=_pose_with_covariance(pose)
    )


def _fix(pose: PoseMsg):
    if pose.wgs84 is None:
        return None
    types = _types()
    covariance = np.asarray(pose.covariance, dtype=float)[:3, :3]  # map axes are ENU
    return types["sensor_msgs/msg/NavSatFix"](
        header=ros_header(pose.stamp, "base_link"),
        status=types["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
        latitude=pose.wgs84["latitude_deg"],
        longitude=pose.wgs84["longitude_deg"],
        altitude=pose.wgs84["altitude_m"],
        position_covariance=covariance.ravel(),
        position_covariance_type=3,  # known
    )


_BUILDERS = {"odometry": _odometry, "pose": _pose, "fix": _fix}
