"""Measurements the estimator takes, as plain immutable values (no I/O, no wire format).

Every `stamp` is the capture time in seconds since the Unix epoch (float64, ~0.2 us resolution).
Vectors are numpy float64 arrays; covariances are full matrices in the frame the field names.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ImuSample:
    """One inertial sample in the IMU's own frame (`frame_id`).

    accel: specific force (m/s^2, gravity included: +9.81 on z at rest, z up).
    gyro: angular rate (rad/s).
    """

    stamp: float
    frame_id: str
    accel: np.ndarray
    gyro: np.ndarray


@dataclass(frozen=True)
class Attitude:
    """AHRS orientation of `frame_id` relative to ENU, as quaternion (x, y, z, w).

    covariance: 3x3 on rotation about the sensor's own axes (rad^2), or None for the configured one.
    """

    stamp: float
    frame_id: str
    quaternion_xyzw: np.ndarray
    covariance: np.ndarray | None = None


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
    latitude_deg: float
    longitude_deg: float
    altitude_m: float
    covariance: np.ndarray | None
    fix_type: int = 1
    satellites: int = 0
    heading_deg: float | None = None
    heading_sigma_deg: float | None = None
    speed_mps: float | None = None
    course_deg: float | None = None


@dataclass(frozen=True)
class Odometry:
    """External odometry of `child_frame_id` (base_link) in the odometry frame `frame_id`.

    Carries a pose (position, quaternion xyzw, 6x6 covariance in order x y z rx ry rz), a twist in
    the child frame (linear m/s, angular rad/s, 6x6 covariance), or both.
    """

    stamp: float
    frame_id: str
    child_frame_id: str
    position: np.ndarray | None = None
    quaternion_xyzw: np.ndarray | None = None
    pose_covariance: np.ndarray | None = None
    linear_velocity: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None
    twist_covariance: np.ndarray | None = None


@dataclass(frozen=True)
class Feature:
    """One detected object (thesis 3.2.3, extended), in its detector's sensor frame.

    object_class: "dock_t", "dock_u", "dock_straight", "buoy", "vessel", ... or "unknown".
    position: (3,) m in the sensor frame; covariance: 3x3 m^2 in the sensor frame.
    velocity: (3,) m/s in the sensor frame, if the detector measures it.
    extent: (3,) m, length/width/height of the bounding box, if known.
    """

    object_class: str
    position: np.ndarray
    covariance: np.ndarray
    confidence: float = 1.0
    orientation_xyzw: np.ndarray | None = None
    velocity: np.ndarray | None = None
    track_id: str | None = None
    extent: np.ndarray | None = None


@dataclass(frozen=True)
class FeatureArray:
    """Everything one detector found in one sensor frame captured at `stamp`.

    planar: the sensor cannot see height (marine radar, 2-D LiDAR); z stays unconstrained.
    """

    stamp: float
    detector: str
    frame_id: str
    features: tuple[Feature, ...]
    planar: bool = False


Measurement = ImuSample | Attitude | GpsFix | Odometry | FeatureArray

# Ties in capture time are broken by kind, so processing order never depends on arrival order:
# inertial data first (it moves the state to the stamp), then the aiding sensors.
KIND_RANK: dict[type, int] = {ImuSample: 0, Attitude: 1, Odometry: 2, GpsFix: 3, FeatureArray: 4}


def kind_name(measurement: Measurement) -> str:
    return {
        ImuSample: "imu",
        Attitude: "attitude",
        GpsFix: "gps",
        Odometry: "odometry",
        FeatureArray: "features",
    }[type(measurement)]


@dataclass(frozen=True)
class Decision:
    """What became of one measurement: accepted, or refused with a machine-readable reason."""

    stamp: float
    kind: str
    accepted: bool
    reason: str = ""
    detail: str = ""
    extra: dict = field(default_factory=dict)
