"""Checks that a measurement is well-formed before it may touch the estimator.

Each failure has its own machine-readable reason so diagnostics can be counted and filtered.
"""

from __future__ import annotations

import math

import numpy as np

from slam.config import SlamConfig
from slam.measurements import Attitude, FeatureArray, GpsFix, ImuSample, Measurement, Odometry
from slam.reorder import Watermark


class Refusal(Exception):
    """A measurement the estimator will not use, with a reason code and a human detail."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


NOT_A_NUMBER = "not_a_number"
INFINITE = "infinite"
BAD_SHAPE = "bad_shape"
COVARIANCE_MISSING = "covariance_missing"
COVARIANCE_NOT_PD = "covariance_not_positive_definite"
COVARIANCE_ABSURD = "covariance_absurd"
UNKNOWN_FRAME = "unknown_frame"
TOO_OLD = "too_old"
FUTURE_TIMESTAMP = "future_timestamp"
SENSOR_DISABLED = "sensor_disabled"
FIX_QUALITY = "fix_quality"
BAD_QUATERNION = "bad_quaternion"
GPS_OUTLIER = "gps_outlier"
NOT_GEOREFERENCED = "not_georeferenced"
OPTIMIZER_FAILURE = "optimizer_failure"
NOT_INITIALIZED = "not_initialized"
IMU_GAP = "imu_gap"


def _finite(name: str, array: np.ndarray) -> None:
    # NaN and infinity both survive a sum, so one reduction clears the common (good) case.
    if math.isfinite(array.sum()):
        return
    if np.any(np.isnan(array)):
        raise Refusal(NOT_A_NUMBER, f"{name} contains NaN: {array.tolist()}")
    if np.any(np.isinf(array)):
        raise Refusal(INFINITE, f"{name} contains an infinite value: {array.tolist()}")


def _vector(name: str, value: np.ndarray | None, size: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (size,):
        raise Refusal(BAD_SHAPE, f"{name} has shape {array.shape}, expected ({size},)")
    _finite(name, array)
    return array


def check_covariance(name: str, value: np.ndarray, size: int) -> np.ndarray:
    """A finite, symmetric, positive-definite `size` x `size` matrix, or a Refusal."""
    matrix = np.asarray(value, dtype=float)
    if matrix.shape != (size, size):
        raise Refusal(BAD_SHAPE, f"{name} has shape {matrix.shape}, expected ({size}, {size})")
    _finite(name, matrix)
    scale = max(float(np.max(np.abs(matrix))), 1e-300)
    if not np.allclose(matrix, matrix.T, rtol=1e-6, atol=1e-9 * scale):
        raise Refusal(COVARIANCE_NOT_PD, f"{name} is not symmetric")
    try:
        np.linalg.cholesky(matrix)
    except np.linalg.LinAlgError:
        eig = np.linalg.eigvalsh(matrix)
        raise Refusal(
            COVARIANCE_NOT_PD, f"{name} is not positive definite (eigenvalues {eig.tolist()})"
        ) from None
    return matrix


def _quaternion(name: str, value: np.ndarray | None) -> np.ndarray:
    q = _vector(name, value, 4)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-3:
        raise Refusal(BAD_QUATERNION, f"{name} has norm {norm:.6f}, expected 1")
    return q / norm


def _frame(config: SlamConfig, frame_id: str, expected: str) -> None:
    known = set(config.vessel.frames) | {config.vessel.base_frame}
    if frame_id not in known:
        raise Refusal(UNKNOWN_FRAME, f"frame {frame_id!r} is not among {sorted(known)}")
    if frame_id != expected:
        raise Refusal(UNKNOWN_FRAME, f"frame {frame_id!r} is not the configured {expected!r}")


def validate(config: SlamConfig, measurement: Measurement) -> None:
    """Raise Refusal when `measurement` is malformed or not expected by this vessel's config."""
    _finite("stamp", np.array([measurement.stamp]))
    match measurement:
        case ImuSample():
            _enabled(config.imu.enabled, "imu")
            _frame(config, measurement.frame_id, config.imu.frame_id)
            _vector("accel", measurement.accel, 3)
            _vector("gyro", measurement.gyro, 3)
        case Attitude():
            _enabled(config.attitude.enabled, "attitude")
            _frame(config, measurement.frame_id, config.attitude.frame_id)
            _quaternion("quaternion_xyzw", measurement.quaternion_xyzw)
            if measurement.covariance is not None:
                check_covariance("covariance", measurement.covariance, 3)
        case GpsFix():
            _validate_gps(config, measurement)
        case Odometry():
            _validate_odometry(config, measurement)
        case FeatureArray():
            _validate_features(config, measurement)
        case _:
            raise Refusal(BAD_SHAPE, f"unsupported measurement type {type(measurement).__name__}")


def _enabled(flag: bool, name: str) -> None:
    if not flag:
        raise Refusal(SENSOR_DISABLED, f"{name} is disabled in this vessel's config")


def _validate_gps(config: SlamConfig, fix: GpsFix) -> None:
    _enabled(config.gps.enabled, "gps")
    _frame(config, fix.frame_id, config.gps.frame_id)
    _vector("position", np.array([fix.latitude_deg, fix.longitude_deg, fix.altitude_m]), 3)
    if not (-90 <= fix.latitude_deg <= 90 and -180 <= fix.longitude_deg <= 180):
        raise Refusal(
            BAD_SHAPE, f"latitude/longitude out of range: {fix.latitude_deg}, {fix.longitude_deg}"
        )
    if fix.fix_type < config.gps.min_fix_type:
        raise Refusal(FIX_QUALITY, f"fix type {fix.fix_type} < {config.gps.min_fix_type}")
    if fix.covariance is None:
        raise Refusal(COVARIANCE_MISSING, "a GPS fix needs its 3x3 ENU covariance")
    covariance = check_covariance("covariance", fix.covariance, 3)
    sigmas = np.sqrt(np.linalg.eigvalsh(covariance))
    if sigmas.min() < config.gps.min_sigma or sigmas.max() > config.gps.max_sigma:
        raise Refusal(
            COVARIANCE_ABSURD,
            f"sigmas {np.round(sigmas, 4).tolist()} m outside "
            f"[{config.gps.min_sigma}, {config.gps.max_sigma}]",
        )
    for name, low, high in (
        ("heading_deg", 0.0, 360.0),
        ("heading_sigma_deg", 1e-6, 180.0),
        ("speed_mps", 0.0, 100.0),
        ("course_deg", 0.0, 360.0),
    ):
        value = getattr(fix, name)
        if value is not None:
            _finite(name, np.array([value]))
            if not low <= value <= high:
                raise Refusal(BAD_SHAPE, f"{name} {value} outside [{low}, {high}]")


def _validate_odometry(config: SlamConfig, odom: Odometry) -> None:
    _enabled(config.odometry.enabled, "odometry")
    if odom.frame_id != config.odometry.frame_id:
        raise Refusal(
            UNKNOWN_FRAME,
            f"odometry frame {odom.frame_id!r} is not the configured {config.odometry.frame_id!r}",
        )
    if odom.child_frame_id != config.odometry.child_frame_id:
        raise Refusal(
            UNKNOWN_FRAME,
            f"odometry child frame {odom.child_frame_id!r} is not "
            f"{config.odometry.child_frame_id!r}",
        )
    has_pose = odom.position is not None
    has_twist = odom.linear_velocity is not None
    if not (has_pose or has_twist):
        raise Refusal(BAD_SHAPE, "odometry carries neither a pose nor a twist")
    if has_pose:
        _vector("position", odom.position, 3)
        _quaternion("quaternion_xyzw", odom.quaternion_xyzw)
        if odom.pose_covariance is None:
            raise Refusal(COVARIANCE_MISSING, "odometry pose needs its 6x6 covariance")
        check_covariance("pose_covariance", odom.pose_covariance, 6)
    if has_twist:
        _vector("linear_velocity", odom.linear_velocity, 3)
        _vector("angular_velocity", odom.angular_velocity, 3)
        if odom.twist_covariance is None:
            raise Refusal(COVARIANCE_MISSING, "odometry twist needs its 6x6 covariance")
        check_covariance("twist_covariance", odom.twist_covariance, 6)


UNKNOWN_DETECTOR = "unknown_detector"
UNKNOWN_CLASS = "unknown_class"


def _validate_features(config: SlamConfig, array: FeatureArray) -> None:
    detector = config.detectors.get(array.detector)
    if detector is None:
        raise Refusal(
            UNKNOWN_DETECTOR, f"detector {array.detector!r} is not among {sorted(config.detectors)}"
        )
    _frame(config, array.frame_id, detector.frame_id)
    for i, feature in enumerate(array.features):
        if feature.object_class not in detector.classes:
            raise Refusal(
                UNKNOWN_CLASS,
                f"features[{i}].class {feature.object_class!r} is not among {detector.classes}",
            )
        _vector(f"features[{i}].position", feature.position, 3)
        check_covariance(f"features[{i}].covariance", feature.covariance, 3)
        if not 0.0 <= feature.confidence <= 1.0:
            raise Refusal(BAD_SHAPE, f"features[{i}].confidence {feature.confidence} not in [0, 1]")
        for name in ("velocity", "extent"):
            value = getattr(feature, name)
            if value is not None:
                _vector(f"features[{i}].{name}", value, 3)
        if feature.orientation_xyzw is not None:
            _quaternion(f"features[{i}].orientation_xyzw", feature.orientation_xyzw)


def check_time(
    config: SlamConfig, measurement: Measurement, received_at: float | None, buffer: Watermark
) -> None:
    """Raise Refusal when `measurement` is stamped ahead of its receive time (s since epoch) or
    too far behind the newest one for `buffer` to put it in order."""
    if received_at is not None and measurement.stamp > received_at + config.estimator.max_future:
        raise Refusal(
            FUTURE_TIMESTAMP,
            f"stamp {measurement.stamp:.3f} is {measurement.stamp - received_at:.3f} s "
            "ahead of the receive time",
        )
    if buffer.is_too_old(measurement.stamp):
        behind = buffer.watermark - measurement.stamp
        raise Refusal(
            TOO_OLD,
            f"stamp {measurement.stamp:.3f} is {behind:.3f} s behind the newest measurement "
            f"(lag {config.estimator.lag} s)",
        )
