"""Wire schema: one typed, validated definition per message, JSON on the wire and in recordings.

Every message carries `schema` (its name and version, e.g. "asv.gps_fix/1"). Times are `stamp`:
capture time in seconds since the Unix epoch (float64). Covariances are row-major nested lists.
Decoding validates types, ranges, shapes and finiteness and names the offending field.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from slam.measurements import (
    Attitude,
    Feature,
    FeatureArray,
    GpsFix,
    ImuSample,
    Measurement,
    Odometry,
)


def _finite(value: float) -> float:
    if not math.isfinite(value):
        raise ValueError("must be a finite number")
    return value


Finite = Annotated[float, AfterValidator(_finite)]
Stamp = Annotated[float, Field(gt=0, lt=4.1e9), AfterValidator(_finite)]  # s since epoch
Vec3 = tuple[Finite, Finite, Finite]
Quat = tuple[Finite, Finite, Finite, Finite]


def _square(size: int):
    def check(rows: list[list[float]]) -> list[list[float]]:
        if len(rows) != size or any(len(row) != size for row in rows):
            raise ValueError(f"must be a {size}x{size} matrix")
        return rows

    return AfterValidator(check)


Cov3 = Annotated[list[list[Finite]], _square(3)]
Cov6 = Annotated[list[list[Finite]], _square(6)]


class Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ImuSampleMsg(Message):
    stamp: Stamp
    accel: Vec3  # m/s^2, specific force in frame_id
    gyro: Vec3  # rad/s


class ImuBatchMsg(Message):
    """IMU samples of one sensor, batched so a 500 Hz IMU is not 500 messages a second."""

    schema_: Literal["asv.imu_batch/1"] = Field("asv.imu_batch/1", alias="schema")
    frame_id: str = Field(min_length=1, max_length=64)
    samples: list[ImuSampleMsg] = Field(min_length=1, max_length=1000)


class AttitudeMsg(Message):
    schema_: Literal["asv.attitude/1"] = Field("asv.attitude/1", alias="schema")
    stamp: Stamp
    frame_id: str = Field(min_length=1, max_length=64)
    quaternion_xyzw: Quat  # orientation of frame_id in ENU
    covariance: Cov3 | None = None  # rad^2 about the sensor axes


class GpsFixMsg(Message):
    schema_: Literal["asv.gps_fix/1"] = Field("asv.gps_fix/1", alias="schema")
    stamp: Stamp
    frame_id: str = Field(min_length=1, max_length=64)
    latitude_deg: Annotated[Finite, Field(ge=-90, le=90)]
    longitude_deg: Annotated[Finite, Field(ge=-180, le=180)]
    altitude_m: Annotated[Finite, Field(ge=-1000, le=100000)]  # WGS84 ellipsoidal height
    covariance: Cov3 | None = None  # m^2, ENU
    fix_type: int = Field(1, ge=0, le=9)  # NMEA GGA quality
    satellites: int = Field(0, ge=0, le=255)
    heading_deg: Annotated[Finite, Field(ge=0, le=360)] | None = None  # true, clockwise from N
    heading_sigma_deg: Annotated[Finite, Field(gt=0, le=180)] | None = None
    speed_mps: Annotated[Finite, Field(ge=0, le=100)] | None = None  # over ground
    course_deg: Annotated[Finite, Field(ge=0, le=360)] | None = None  # over ground, from N


class OdometryMsg(Message):
    schema_: Literal["asv.odometry/1"] = Field("asv.odometry/1", alias="schema")
    stamp: Stamp
    frame_id: str = Field(min_length=1, max_length=64)
    child_frame_id: str = Field(min_length=1, max_length=64)
    position: Vec3 | None = None
    quaternion_xyzw: Quat | None = None
    pose_covariance: Cov6 | None = None  # x y z rx ry rz
    linear_velocity: Vec3 | None = None  # m/s in child frame
    angular_velocity: Vec3 | None = None  # rad/s in child frame
    twist_covariance: Cov6 | None = None  # vx vy vz wx wy wz


class FeatureMsg(Message):
    """One detected object (thesis 3.2.3, extended). Positions in the array's sensor frame."""

    object_class: str = Field(alias="class", min_length=1, max_length=32)
    position: Vec3  # m
    covariance: Cov3  # m^2
    confidence: Annotated[Finite, Field(ge=0, le=1)] = 1.0
    orientation_xyzw: Quat | None = None
    velocity: Vec3 | None = None  # m/s in the sensor frame
    track_id: str | None = Field(None, max_length=64)  # the detector's own tracker: a hint
    extent: Vec3 | None = None  # m: length, width, height of the bounding box


class FeatureArrayMsg(Message):
    """A detector's output for one sensor frame (`<prefix>/features/<detector>`)."""

    schema_: Literal["asv.feature_array/1"] = Field("asv.feature_array/1", alias="schema")
    stamp: Stamp  # capture time of the sensor data, not the detector's finishing time
    detector: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_\-]+$")
    frame_id: str = Field(min_length=1, max_length=64)
    planar: bool = False  # 2-D sensor (radar, 2-D LiDAR): height is unobserved
    features: list[FeatureMsg] = Field(max_length=512)


InputMessage = Annotated[
    ImuBatchMsg | AttitudeMsg | GpsFixMsg | OdometryMsg | FeatureArrayMsg,
    Field(discriminator="schema_"),
]
_INPUT = TypeAdapter(InputMessage)
INPUT_SCHEMAS = (
    "asv.imu_batch/1",
    "asv.attitude/1",
    "asv.gps_fix/1",
    "asv.odometry/1",
    "asv.feature_array/1",
)


class SchemaError(ValueError):
    """A payload that is not a valid message; `field` names the first offending one."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field


def decode_input(payload: bytes | str | dict) -> Message:
    """Validate a JSON payload (or an already parsed object) as one of the input messages."""
    try:
        if isinstance(payload, dict):
            return _INPUT.validate_python(payload)
        return _INPUT.validate_json(payload)
    except ValidationError as error:
        first = error.errors()[0]
        location = ".".join(str(p) for p in first["loc"] if p not in INPUT_SCHEMAS) or "message"
        if first["type"] in ("union_tag_invalid", "union_tag_not_found"):
            location = "schema"
        message = first["msg"].replace("'schema_' | ", "")
        raise SchemaError(location.replace("schema_", "schema"), message) from None


def encode(message: Message) -> str:
    return message.model_dump_json(by_alias=True, exclude_none=True)


def _array(value) -> np.ndarray | None:
    return None if value is None else np.asarray(value, dtype=float)


def to_measurements(message: Message) -> list[Measurement]:
    """Wire message -> estimator measurements (an IMU batch becomes several samples)."""
    match message:
        case ImuBatchMsg():
            return [
                ImuSample(s.stamp, message.frame_id, np.array(s.accel), np.array(s.gyro))
                for s in message.samples
            ]
        case AttitudeMsg():
            return [
                Attitude(
                    message.stamp,
                    message.frame_id,
                    np.array(message.quaternion_xyzw),
                    _array(message.covariance),
                )
            ]
        case GpsFixMsg():
            return [
                GpsFix(
                    message.stamp,
                    message.frame_id,
                    message.latitude_deg,
                    message.longitude_deg,
                    message.altitude_m,
                    _array(message.covariance),
                    message.fix_type,
                    message.satellites,
                    message.heading_deg,
                    message.heading_sigma_deg,
                    message.speed_mps,
                    message.course_deg,
                )
            ]
        case FeatureArrayMsg():
            features = tuple(
                Feature(
                    f.object_class,
                    np.array(f.position),
                    np.array(f.covariance),
                    f.confidence,
                    _array(f.orientation_xyzw),
                    _array(f.velocity),
                    f.track_id,
                    _array(f.extent),
                )
                for f in message.features
            )
            return [
                FeatureArray(
                    message.stamp, message.detector, message.frame_id, features, message.planar
                )
            ]
        case OdometryMsg():
            return [
                Odometry(
                    message.stamp,
                    message.frame_id,
                    message.child_frame_id,
                    _array(message.position),
                    _array(message.quaternion_xyzw),
                    _array(message.pose_covariance),
                    _array(message.linear_velocity),
                    _array(message.angular_velocity),
                    _array(message.twist_covariance),
                )
            ]
    raise TypeError(f"not an input message: {type(message).__name__}")


def _list(value: np.ndarray | None):
    return None if value is None else np.asarray(value).tolist()


def from_measurement(measurement: Measurement) -> Message:
    """Estimator measurement -> wire message (IMU samples one per batch; see `batch_imu`)."""
    match measurement:
        case FeatureArray():
            return FeatureArrayMsg(
                stamp=measurement.stamp,
                detector=measurement.detector,
                frame_id=measurement.frame_id,
                planar=measurement.planar,
                features=[
                    FeatureMsg.model_validate(
                        {
                            "class": f.object_class,
                            "position": _list(f.position),
                            "covariance": _list(f.covariance),
                            "confidence": f.confidence,
                            "orientation_xyzw": _list(f.orientation_xyzw),
                            "velocity": _list(f.velocity),
                            "track_id": f.track_id,
                            "extent": _list(f.extent),
                        }
                    )
                    for f in measurement.features
                ],
            )
        case ImuSample():
            return batch_imu([measurement])
        case Attitude():
            return AttitudeMsg(
                stamp=measurement.stamp,
                frame_id=measurement.frame_id,
                quaternion_xyzw=_list(measurement.quaternion_xyzw),
                covariance=_list(measurement.covariance),
            )
        case GpsFix():
            return GpsFixMsg(
                stamp=measurement.stamp,
                frame_id=measurement.frame_id,
                latitude_deg=measurement.latitude_deg,
                longitude_deg=measurement.longitude_deg,
                altitude_m=measurement.altitude_m,
                covariance=_list(measurement.covariance),
                fix_type=measurement.fix_type,
                satellites=measurement.satellites,
                heading_deg=measurement.heading_deg,
                heading_sigma_deg=measurement.heading_sigma_deg,
                speed_mps=measurement.speed_mps,
                course_deg=measurement.course_deg,
            )
        case Odometry():
            return OdometryMsg(
                stamp=measurement.stamp,
                frame_id=measurement.frame_id,
                child_frame_id=measurement.child_frame_id,
                position=_list(measurement.position),
                quaternion_xyzw=_list(measurement.quaternion_xyzw),
                pose_covariance=_list(measurement.pose_covariance),
                linear_velocity=_list(measurement.linear_velocity),
                angular_velocity=_list(measurement.angular_velocity),
                twist_covariance=_list(measurement.twist_covariance),
            )
    raise TypeError(f"not a measurement: {type(measurement).__name__}")


def batch_imu(samples: list[ImuSample]) -> ImuBatchMsg:
    return ImuBatchMsg(
        frame_id=samples[0].frame_id,
        samples=[
            ImuSampleMsg(stamp=s.stamp, accel=s.accel.tolist(), gyro=s.gyro.tolist())
            for s in samples
        ],
    )


def key_for(message: Message) -> str:
    """Key suffix under the vessel prefix, e.g. 'sensors/gps'."""
    if isinstance(message, FeatureArrayMsg):
        return f"features/{message.detector}"
    return {
        ImuBatchMsg: "sensors/imu",
        AttitudeMsg: "sensors/attitude",
        GpsFixMsg: "sensors/gps",
        OdometryMsg: "sensors/odom",
    }[type(message)]


class PoseMsg(Message):
    """The vessel's pose (`<prefix>/slam/pose`): base_link in map (ENU at the datum).

    covariance: 6x6, order x y z rx ry rz, position in map axes, rotation about map axes.
    propagated: true when IMU-propagated past the newest keyframe (`keyframe_stamp`).
    """

    schema_: Literal["asv.pose/1"] = Field("asv.pose/1", alias="schema")
    stamp: Stamp
    frame_id: str = "map"
    position: Vec3
    quaternion_xyzw: Quat
    velocity: Vec3
    covariance: Cov6
    keyframe: int
    keyframe_stamp: Stamp
    propagated: bool
    wgs84: dict | None = None  # latitude_deg, longitude_deg, altitude_m
    utm: dict | None = None  # epsg, zone, easting, northing, altitude


class DiagnosticMsg(Message):
    """A refused input (`<prefix>/slam/diagnostics`). `stamp` is the receive time."""

    schema_: Literal["asv.diagnostic/1"] = Field("asv.diagnostic/1", alias="schema")
    stamp: Stamp
    key: str
    reason: str
    field: str | None = None
    detail: str
    capture_stamp: float | None = None
