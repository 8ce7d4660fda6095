"""The fused pose and the map as ROS 2 messages (CDR): nav_msgs/Odometry and
geometry_msgs/PoseWithCovarianceStamped of base_link in map, tf2_msgs/TFMessage of map -> odom ->
base_link, sensor_msgs/NavSatFix of the fused position when the map is tied to WGS84 (all at
`pose_rate`), and visualization_msgs/MarkerArray of the topological map (at `map_changes_rate`,
transport.ros2.markers); with rmw_zenoh's attachment for its keys."""

from __future__ import annotations

import hashlib
import struct
import time

import numpy as np
import zenoh
from scipy.spatial.transform import Rotation

from transport.ros2.markers import graph_markers
from transport.ros2.messages import key_of, liveliness_tokens, ros_header, typestore
from transport.wire.schema import PoseMsg

OUTPUT_TYPES = {
    "odometry": "nav_msgs/msg/Odometry",
    "pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "fix": "sensor_msgs/msg/NavSatFix",
    "tf": "tf2_msgs/msg/TFMessage",
    "markers": "visualization_msgs/msg/MarkerArray",
}
POSE_OUTPUTS = ("odometry", "pose", "fix", "tf")  # the others follow the map, not the pose
# Every output on the topics docs/ros2.md suggests: `[ros2] outputs = ...` of a vessel that wants
# them all.
EVERY_OUTPUT = {
    "/asv/odom": "odometry",
    "/asv/pose": "pose",
    "/asv/fix": "fix",
    "/tf": "tf",
    "/asv/map_markers": "markers",
}
UNKNOWN_TWIST_VARIANCE = 1e4  # the pose message carries no velocity covariance: "not known"


def encode_output(pose: PoseMsg, kind: str, odom: OdomFrame | None = None) -> bytes | None:
    """`pose` as CDR of `kind`'s type; None for a fix while the map is not georeferenced. A TF
    message carries `odom`'s frame, advanced to this pose."""
    message = (odom or OdomFrame()).tf_message(pose) if kind == "tf" else _BUILDERS[kind](pose)
    return None if message is None else serialize(message, kind)


def serialize(message, kind: str) -> bytes:
    return bytes(typestore().serialize_cdr(message, OUTPUT_TYPES[kind]))


class OdomFrame:
    """REP-105's odom frame: base_link's position in it is dead-reckoned (the estimated velocity
    integrated), so it moves continuously; map -> odom is the translation that carries every
    correction (a GPS fix, a re-observed landmark). Orientation is the estimate's in both (map
    -> odom has no rotation): a heading correction turns base_link in odom by that small angle.
    odom coincides with map at the first pose."""

    def __init__(self) -> None:
        self.position: np.ndarray | None = None  # base_link in odom
        self.stamp = 0.0

    def advance(self, pose: PoseMsg) -> np.ndarray:
        """base_link's position in odom at `pose.stamp`."""
        if self.position is None:
            self.position = np.array(pose.position, dtype=float)
        elif pose.stamp > self.stamp:
            self.position = self.position + np.asarray(pose.velocity) * (pose.stamp - self.stamp)
        self.stamp = max(self.stamp, pose.stamp)
        return self.position

    def tf_message(self, pose: PoseMsg):
        types = _types()
        in_odom = self.advance(pose)
        map_to_odom = np.asarray(pose.position) - in_odom
        return types["tf2_msgs/msg/TFMessage"](
            transforms=[
                _transform(pose.stamp, "map", "odom", map_to_odom, (0.0, 0.0, 0.0, 1.0)),
                _transform(pose.stamp, "odom", "base_link", in_odom, pose.quaternion_xyzw),
            ]
        )


def _transform(stamp: float, parent: str, child: str, translation, xyzw):
    types = _types()
    x, y, z, w = xyzw
    return types["geometry_msgs/msg/TransformStamped"](
        header=ros_header(stamp, parent),
        child_frame_id=child,
        transform=types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](*map(float, translation)),
            rotation=types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
        ),
    )


class RosPublishers:
    """The configured `ros2.outputs`, each a Zenoh publisher on its topic's key; under
    rmw_zenoh's convention each message carries its attachment (a sequence number per
    publisher from 1, the time it was sent, the publisher's gid)."""

    def __init__(self, session: zenoh.Session, config) -> None:
        self.rmw = config.ros2.keys == "rmw_zenoh"
        self.odom = OdomFrame()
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

    @property
    def wants_markers(self) -> bool:
        return any(kind == "markers" for _, kind, *_ in self.publishers)

    def put(self, pose: PoseMsg) -> None:
        """The pose outputs."""
        for entry in self.publishers:
            if entry[1] in POSE_OUTPUTS:
                self._send(entry, encode_output(pose, entry[1], self.odom))

    def put_markers(self, graph: dict) -> None:
        """The topological map (`asv.graph/1`) on the markers outputs."""
        payload = serialize(graph_markers(graph), "markers")
        for entry in self.publishers:
            if entry[1] == "markers":
                self._send(entry, payload)

    def _send(self, entry: list, payload: bytes | None) -> None:
        publisher, _, gid, sequence = entry
        if payload is None:
            return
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
