"""Measurements the estimator takes, as plain immutable values (no I/O, no wire format).

Every `stamp` is the capture time in seconds since the Unix epoch (float64, ~0.2 us resolution).
Vectors are numpy float64 arrays; covariances are full matrices in the frame the field names.
"""

from __future__ import annotations

from dataclasses import MISSING, dataclass, field
from typing import Any, Protocol

import numpy as np


def spec(default: Any = MISSING, *, shape: tuple[int, ...] | None = None, **bounds: Any) -> Any:
    """A measurement field with what its values may be: an array's `shape`, and bounds
    (`ge`, `le`, `gt`, `max_length`, `pattern`, `alias`) that the wire schema, generated from these
    fields (transport.wire.schema), enforces when it decodes."""
    metadata = {"spec": {"shape": shape, **bounds}}
    return field(default=default, metadata=metadata)


@dataclass(frozen=True)
class ImuSample:
    """One inertial sample in the IMU's own frame (`frame_id`).

    accel: specific force (m/s^2, gravity included: +9.81 on z at rest, z up).
    gyro: angular rate (rad/s).
    """

    stamp: float
    frame_id: str
    accel: np.ndarray = spec(shape=(3,))
    gyro: np.ndarray = spec(shape=(3,))


@dataclass(frozen=True)
class Attitude:
    """AHRS orientation of `frame_id` relative to ENU, as quaternion (x, y, z, w).

    covariance: 3x3 on rotation about the sensor's own axes (rad^2), or None for the configured one.
    """

    stamp: float
    frame_id: str
    quaternion_xyzw: np.ndarray = spec(shape=(4,))
    covariance: np.ndarray | None = spec(None, shape=(3, 3))


@dataclass(frozen=True)
class GpsFix:
    """A WGS84 fix of the antenna `frame_id`.

    covariance: 3x3 in local ENU at the fix (m^2), as in sensor_msgs/NavSatFix; None if missing.
    fix_type: 0 none, 1 single, 2 DGPS/SBAS, 4 RTK fixed, 5 RTK float (NMEA GGA quality).
    heading_deg: true heading of a dual-antenna (or gyrocompass) baseline, degrees clockwise from
    true north (NMEA HDT/THS), with its 1-sigma in degrees if the receiver gives one.
    speed_mps, course_deg: speed over ground (m/s) and course over ground (degrees clockwise
    from true north; None when the receiver has none, e.g. at rest) (NMEA VTG/RMC).
    """

    stamp: float
    frame_id: str
    latitude_deg: float = spec(ge=-90, le=90)
    longitude_deg: float = spec(ge=-180, le=180)
    altitude_m: float = spec(ge=-1000, le=100000)  # WGS84 ellipsoidal height
    covariance: np.ndarray | None = spec(shape=(3, 3))
    fix_type: int = spec(1, ge=0, le=9)
    satellites: int = spec(0, ge=0, le=255)
    heading_deg: float | None = spec(None, ge=0, le=360)
    heading_sigma_deg: float | None = spec(None, gt=0, le=180)
    speed_mps: float | None = spec(None, ge=0, le=100)
    course_deg: float | None = spec(None, ge=0, le=360)


@dataclass(frozen=True)
class Odometry:
    """External odometry of `child_frame_id` (base_link) in the odometry frame `frame_id`.

    Carries a pose (position, quaternion xyzw, 6x6 covariance in order x y z rx ry rz), a twist in
    the child frame (linear m/s, angular rad/s, 6x6 covariance), or both.
    """

    stamp: float
    frame_id: str
    child_frame_id: str
    position: np.ndarray | None = spec(None, shape=(3,))
    quaternion_xyzw: np.ndarray | None = spec(None, shape=(4,))
    pose_covariance: np.ndarray | None = spec(None, shape=(6, 6))
    linear_velocity: np.ndarray | None = spec(None, shape=(3,))
    angular_velocity: np.ndarray | None = spec(None, shape=(3,))
    twist_covariance: np.ndarray | None = spec(None, shape=(6, 6))


@dataclass(frozen=True)
class Feature:
    """One detected object (thesis 3.2.3, extended), in its detector's sensor frame.

    object_class: "dock_t", "dock_u", "dock_l", "dock_straight", "buoy", "vessel", ... or
    "unknown".
    position: (3,) m in the sensor frame; covariance: 3x3 m^2 in the sensor frame.
    velocity: (3,) m/s in the sensor frame, if the detector measures it.
    extent: (3,) m, length/width/height of the bounding box, if known.
    """

    object_class: str = spec(alias="class", max_length=32)
    position: np.ndarray = spec(shape=(3,))
    covariance: np.ndarray = spec(shape=(3, 3))
    confidence: float = spec(1.0, ge=0, le=1)
    orientation_xyzw: np.ndarray | None = spec(None, shape=(4,))
    velocity: np.ndarray | None = spec(None, shape=(3,))
    track_id: str | None = spec(None, max_length=64)  # the detector's own tracker: a hint
    extent: np.ndarray | None = spec(None, shape=(3,))


@dataclass(frozen=True)
class FeatureArray:
    """Everything one detector found in one sensor frame captured at `stamp`.

    planar: the sensor cannot see height (marine radar, 2-D LiDAR); z stays unconstrained.
    """

    stamp: float
    detector: str = spec(max_length=64, pattern=r"^[A-Za-z0-9_\-]+$")
    frame_id: str
    features: tuple[Feature, ...] = spec(max_length=512)
    planar: bool = False


class Measurement(Protocol):
    """Any measurement kind (`slam.sensors` lists them): a frozen dataclass with a capture
    `stamp`, s since epoch."""

    stamp: float


@dataclass(frozen=True)
class Decision:
    """What became of one measurement: accepted, or refused with a machine-readable reason."""

    stamp: float
    kind: str
    accepted: bool
    reason: str = ""
    detail: str = ""
    extra: dict = field(default_factory=dict)
    key: str | None = None  # the key suffix it came on ("sensors/gps"); None: no one input
