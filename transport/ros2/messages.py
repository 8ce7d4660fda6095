"""ROS 2 driver messages as asv-slam inputs: CDR payloads (as zenoh-bridge-ros2dds carries them:
plain CDR with its 4-byte encapsulation header) decoded with rosbags' typestore, no ROS install.

sensor_msgs/NavSatFix becomes a GPS fix, sensor_msgs/Imu an IMU sample (and an attitude when its
orientation covariance says the orientation is valid), nav_msgs/Odometry an odometry message and
geometry_msgs/TwistWithCovarianceStamped one with its twist only.
`header.stamp` is the capture time; `header.frame_id` maps to one of the vessel's frames through
the config's `ros2.frames` (else it is taken as one). What is not a valid CDR message of the
topic's type is a `SchemaError`, as bad JSON is: an `invalid_message` diagnostic.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from functools import cache

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from slam.measurements import (
    Attitude,
    Feature,
    FeatureArray,
    GpsFix,
    ImuSample,
    Measurement,
    Odometry,
)
from transport.wire.schema import Message, SchemaError, from_measurement

# sensor_msgs/NavSatStatus -> NMEA fix quality: no fix, single, SBAS, ground-based augmentation.
FIX_TYPES = {-1: 0, 0: 1, 1: 2, 2: 2}
UNKNOWN_ALTITUDE_SIGMA = 10.0  # m, for a NavSatFix without altitude (NaN)


# vision_msgs (4.x, as in Humble and later), which rosbags does not ship: registered from its
# .msg definitions.
VISION_MSGS = {
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/BoundingBox3D": "geometry_msgs/Pose center\ngeometry_msgs/Vector3 size\n",
    "vision_msgs/msg/Detection3D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox3D bbox\nstring id\n"
    ),
    "vision_msgs/msg/Detection3DArray": (
        "std_msgs/Header header\nvision_msgs/Detection3D[] detections\n"
    ),
}


@cache
def typestore():
    """The ROS 2 Humble message definitions (rosbags ships them; no ROS install), and
    vision_msgs' target lists."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    types = {}
    for name, text in VISION_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def decode(payload: bytes, kind: str, frames: Mapping[str, str]) -> list[Message]:
    """One CDR payload of the topic's `kind` (gps, imu, odometry, twist, or `detections:<the
    detector>`) -> asv-slam input messages."""
    type_name = type_of(kind)
    try:
        ros = typestore().deserialize_cdr(payload, type_name)
    except Exception as error:  # rosbags raises what its parser meets: a short or bad buffer
        raise SchemaError("payload", f"not a CDR {type_name}: {error}") from None
    return convert(ros, kind, frames)


def convert(ros, kind: str, frames: Mapping[str, str]) -> list[Message]:
    """A deserialized ROS message of `kind`'s type (from CDR, or from a bag) -> input messages;
    what the wire schema refuses (a latitude past the pole) is a `SchemaError`."""
    base, _, detector = kind.partition(":")
    measurements = (
        _targets(ros, frames, detector) if base == "detections" else CONVERTERS[kind](ros, frames)
    )
    try:
        return [from_measurement(measurement) for measurement in measurements]
    except ValueError as error:
        raise SchemaError(type_of(kind), str(error)) from None


def type_of(kind: str) -> str:
    return TYPES[kind.partition(":")[0]]


def encode(message, kind: str) -> bytes:
    """A rosbags message object of `kind`'s type as CDR (for tests and tools)."""
    return bytes(typestore().serialize_cdr(message, type_of(kind)))


def stamp_of(header) -> float:
    """A ROS header's stamp in s since epoch."""
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def frame_of(header, frames: Mapping[str, str]) -> str:
    """A ROS header's frame_id as the vessel's frame, through `ros2.frames`."""
    return frames.get(header.frame_id, header.frame_id)


def _fix(ros, frames: Mapping[str, str]) -> list[Measurement]:
    """NavSatFix: its covariance is ENU (m^2) already; its type says how far to trust it:
    unknown (None: the estimator's default), approximated or known (taken whole), diagonal known
    (its diagonal)."""
    covariance = np.asarray(ros.position_covariance, dtype=float).reshape(3, 3)
    kind = int(ros.position_covariance_type)
    if kind == ros.COVARIANCE_TYPE_UNKNOWN:
        covariance = None
    elif kind == ros.COVARIANCE_TYPE_DIAGONAL_KNOWN:
        covariance = np.diag(np.diag(covariance))
    altitude = float(ros.altitude)
    if not np.isfinite(altitude):  # no altitude: unknown, not 0
        altitude = 0.0
        if covariance is not None:
            covariance = covariance.copy()
            covariance[2, 2] = UNKNOWN_ALTITUDE_SIGMA**2
    fix = GpsFix(
        stamp_of(ros.header),
        frame_of(ros.header, frames),
        float(ros.latitude),
        float(ros.longitude),
        altitude,
        covariance,
        FIX_TYPES.get(int(ros.status.status), 0),
    )
    return [fix]


def _imu(ros, frames: Mapping[str, str]) -> list[Measurement]:
    """Imu: specific force and rate (REP-145: gravity not removed); its orientation (ENU, as
    REP-103 has it) as an AHRS attitude unless orientation_covariance[0] is -1 ("no
    orientation"); an all-zero covariance is "unknown": the configured one."""
    stamp, frame = stamp_of(ros.header), frame_of(ros.header, frames)
    accel = ros.linear_acceleration
    rate = ros.angular_velocity
    out: list[Measurement] = [
        ImuSample(
            stamp, frame, np.array([accel.x, accel.y, accel.z]), np.array([rate.x, rate.y, rate.z])
        )
    ]
    covariance = np.asarray(ros.orientation_covariance, dtype=float).reshape(3, 3)
    if covariance[0, 0] != -1.0:
        q = ros.orientation
        known = covariance if np.any(covariance) else None
        out.append(Attitude(stamp, frame, np.array([q.x, q.y, q.z, q.w]), known))
    return out


def _odometry(ros, frames: Mapping[str, str]) -> list[Measurement]:
    """Odometry: the pose of child_frame_id in header.frame_id and its twist in the child frame,
    each with its 6x6 covariance (x y z rx ry rz, as ours)."""
    pose, twist = ros.pose.pose, ros.twist.twist
    odometry = Odometry(
        stamp_of(ros.header),
        frame_of(ros.header, frames),
        frames.get(ros.child_frame_id, ros.child_frame_id),
        position=np.array([pose.position.x, pose.position.y, pose.position.z]),
        quaternion_xyzw=np.array(
            [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]
        ),
        pose_covariance=np.asarray(ros.pose.covariance, dtype=float).reshape(6, 6),
        linear_velocity=np.array([twist.linear.x, twist.linear.y, twist.linear.z]),
        angular_velocity=np.array([twist.angular.x, twist.angular.y, twist.angular.z]),
        twist_covariance=np.asarray(ros.twist.covariance, dtype=float).reshape(6, 6),
    )
    return [odometry]


def _twist(ros, frames: Mapping[str, str]) -> list[Measurement]:
    """TwistWithCovarianceStamped (a Doppler log, a visual odometry's velocity): the twist of
    its header's frame (the child, base_link), as odometry in the frame `odom` maps to."""
    twist = ros.twist.twist
    odometry = Odometry(
        stamp_of(ros.header),
        frames.get("odom", "odom"),
        frame_of(ros.header, frames),
        linear_velocity=np.array([twist.linear.x, twist.linear.y, twist.linear.z]),
        angular_velocity=np.array([twist.angular.x, twist.angular.y, twist.angular.z]),
        twist_covariance=np.asarray(ros.twist.covariance, dtype=float).reshape(6, 6),
    )
    return [odometry]


def _targets(ros, frames: Mapping[str, str], detector: str) -> list[Measurement]:
    """Detection3DArray (a radar's or a LiDAR tracker's target list): each detection's best
    hypothesis as a feature of `detector` at its pose (the box centre when the pose is zero),
    with the pose's position covariance, the box size as its extent, its id as a track id."""
    features = []
    for detection in ros.detections:
        if not detection.results:
            continue
        best = max(detection.results, key=lambda result: result.hypothesis.score)
        position = best.pose.pose.position
        centre = np.array([position.x, position.y, position.z])
        if not np.any(centre):
            box = detection.bbox.center.position
            centre = np.array([box.x, box.y, box.z])
        size = detection.bbox.size
        features.append(
            Feature(
                object_class=best.hypothesis.class_id,
                position=centre,
                covariance=np.asarray(best.pose.covariance, dtype=float).reshape(6, 6)[:3, :3],
                confidence=float(np.clip(best.hypothesis.score, 0.0, 1.0)),
                track_id=detection.id or None,
                extent=np.array([size.x, size.y, size.z]) if size.x > 0 else None,
            )
        )
    stamp, frame = stamp_of(ros.header), frame_of(ros.header, frames)
    return [FeatureArray(stamp, detector, frame, tuple(features))]


TYPES = {
    "gps": "sensor_msgs/msg/NavSatFix",
    "imu": "sensor_msgs/msg/Imu",
    "odometry": "nav_msgs/msg/Odometry",
    "twist": "geometry_msgs/msg/TwistWithCovarianceStamped",
    "detections": "vision_msgs/msg/Detection3DArray",
}
CONVERTERS: dict[str, Callable] = {
    "gps": _fix,
    "imu": _imu,
    "odometry": _odometry,
    "twist": _twist,
}


def bridge_key(topic: str, namespace: str = "") -> str:
    """The Zenoh key zenoh-bridge-ros2dds routes a topic on: its name without the leading slash,
    under the bridge's namespace if it has one (`/fix`, namespace `/boat`: `boat/fix`)."""
    parts = [namespace.strip("/"), topic.strip("/")]
    return "/".join(part for part in parts if part)


def rmw_zenoh_key(topic: str, type_name: str, domain_id: int = 0) -> str:
    """The key rmw_zenoh publishes a topic on: `<domain>/<topic>/<DDS type>/<type hash>`, the
    hash as REP-2016 defines it (RIHS01, over the type's description; rosbags computes it)."""
    package, _, name = type_name.split("/")
    dds_type = f"{package}::msg::dds_::{name}_"
    return f"{domain_id}/{topic.strip('/')}/{dds_type}/{typestore().hash_rihs01(type_name)}"


def key_of(config, topic: str, type_name: str) -> str:
    """A topic's Zenoh key by the config's `ros2.keys` convention."""
    ros = config.ros2
    if ros.keys == "rmw_zenoh":
        return rmw_zenoh_key(topic, type_name, ros.domain_id)
    return bridge_key(topic, ros.namespace)


def input_kinds(config) -> dict[str, str]:
    """Topic -> input kind of `[ros2]`: its topics, and its target lists as `detections:<the
    detector>`."""
    kinds = dict(config.ros2.topics)
    kinds.update({topic: f"detections:{name}" for topic, name in config.ros2.detections.items()})
    return kinds


def topic_keys(config) -> dict[str, str]:
    """Each mapped input topic's Zenoh key -> input kind."""
    return {key_of(config, t, type_of(kind)): kind for t, kind in input_kinds(config).items()}


def to_ros(measurement: Measurement):
    """An input measurement as the ROS 2 message it would have come as (type name, message):
    GpsFix -> NavSatFix (covariance known, or unknown when it has none), ImuSample -> Imu
    (no orientation), a twist-only Odometry -> TwistWithCovarianceStamped; None for the other
    kinds."""
    types = typestore().types
    header = ros_header(measurement.stamp, measurement.frame_id)
    if isinstance(measurement, GpsFix):
        known = measurement.covariance is not None
        return TYPES["gps"], types["sensor_msgs/msg/NavSatFix"](
            header=header,
            status=types["sensor_msgs/msg/NavSatStatus"](
                status={0: -1, 1: 0, 2: 1}.get(measurement.fix_type, 2), service=1
            ),
            latitude=measurement.latitude_deg,
            longitude=measurement.longitude_deg,
            altitude=measurement.altitude_m,
            position_covariance=measurement.covariance.ravel() if known else np.zeros(9),
            position_covariance_type=3 if known else 0,
        )
    vector = types["geometry_msgs/msg/Vector3"]
    if isinstance(measurement, ImuSample):
        return TYPES["imu"], types["sensor_msgs/msg/Imu"](
            header=header,
            orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.array([-1.0, *np.zeros(8)]),
            angular_velocity=vector(*measurement.gyro),
            angular_velocity_covariance=np.zeros(9),
            linear_acceleration=vector(*measurement.accel),
            linear_acceleration_covariance=np.zeros(9),
        )
    if isinstance(measurement, Odometry) and measurement.position is None:
        return TYPES["twist"], _twist_message(types, measurement)
    return None


def _twist_message(types, odometry: Odometry):
    """A twist-only odometry (a DVL's, a log's speed) as TwistWithCovarianceStamped of its child
    frame, as `_twist` reads it back."""
    vector = types["geometry_msgs/msg/Vector3"]
    twist = types["geometry_msgs/msg/Twist"](
        linear=vector(*odometry.linear_velocity), angular=vector(*odometry.angular_velocity)
    )
    return types["geometry_msgs/msg/TwistWithCovarianceStamped"](
        header=ros_header(odometry.stamp, odometry.child_frame_id),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](
            twist=twist, covariance=np.asarray(odometry.twist_covariance, dtype=float).ravel()
        ),
    )


def ros_header(stamp: float, frame: str):
    """std_msgs/Header of a stamp (s since epoch) and frame."""
    types = typestore().types
    sec = int(np.floor(stamp))
    time = types["builtin_interfaces/msg/Time"](
        sec=sec, nanosec=min(round((stamp - sec) * 1e9), 999_999_999)
    )
    return types["std_msgs/msg/Header"](stamp=time, frame_id=frame)


NODE_NAME = "asv_slam"
DEFAULT_QOS = "::,10:,:,:,,"  # rmw_zenoh's QoS in a token: reliable, volatile, keep-last 10


def liveliness_tokens(config, zid: str, outputs: dict[str, str]) -> list[str]:
    """The liveliness tokens rmw_zenoh declares for a node, its subscriptions (MS: the mapped
    input topics) and its publishers (MP: `outputs`, topic -> ROS type), which make them visible
    to `ros2 node list` and `ros2 topic list`: `@ros2_lv/<domain>/<zid>/<node id>/<entity
    id>/<kind>/<enclave>/<namespace>/<node>[/<topic>/<DDS type>/<hash>/<qos>]`, names with their
    slashes as `%`."""
    domain = config.ros2.domain_id
    node = f"@ros2_lv/{domain}/{zid}/0/0/NN/%/%/{NODE_NAME}"
    entities = [("MS", t, TYPES[kind]) for t, kind in config.ros2.topics.items()]
    entities += [("MS", t, TYPES["detections"]) for t in config.ros2.detections]
    entities += [("MP", topic, type_name) for topic, type_name in outputs.items()]
    tokens = [node]
    for entity_id, (kind, topic, type_name) in enumerate(entities, start=1):
        package, _, name = type_name.split("/")
        mangled = "%" + topic.strip("/").replace("/", "%")
        tokens.append(
            f"@ros2_lv/{domain}/{zid}/0/{entity_id}/{kind}/%/%/{NODE_NAME}/{mangled}/"
            f"{package}::msg::dds_::{name}_/{typestore().hash_rihs01(type_name)}/{DEFAULT_QOS}"
        )
    return tokens
