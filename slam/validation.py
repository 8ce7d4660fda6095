"""Checks that a measurement is well-formed before it may touch the estimator: the reasons and
the checks each sensor module's `validate` is made of, and the stamp check of every kind.

Each failure has its own machine-readable reason so diagnostics can be counted and filtered.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from slam.config import SlamConfig
from slam.measurements import Measurement

if TYPE_CHECKING:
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
UNKNOWN_DETECTOR = "unknown_detector"
UNKNOWN_CLASS = "unknown_class"


def check_finite(name: str, array: np.ndarray) -> None:
    # NaN and infinity both survive a sum, so one reduction clears the common (good) case.
    if math.isfinite(array.sum()):
        return
    if np.any(np.isnan(array)):
        raise Refusal(NOT_A_NUMBER, f"{name} contains NaN: {array.tolist()}")
    if np.any(np.isinf(array)):
        raise Refusal(INFINITE, f"{name} contains an infinite value: {array.tolist()}")


def check_vector(name: str, value: np.ndarray | None, size: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (size,):
        raise Refusal(BAD_SHAPE, f"{name} has shape {array.shape}, expected ({size},)")
    check_finite(name, array)
    return array


def check_covariance(name: str, value: np.ndarray, size: int) -> np.ndarray:
    """A finite, symmetric, positive-definite `size` x `size` matrix, or a Refusal."""
    matrix = np.asarray(value, dtype=float)
    if matrix.shape != (size, size):
        raise Refusal(BAD_SHAPE, f"{name} has shape {matrix.shape}, expected ({size}, {size})")
    check_finite(name, matrix)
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


def check_quaternion(name: str, value: np.ndarray | None) -> np.ndarray:
    q = check_vector(name, value, 4)
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-3:
        raise Refusal(BAD_QUATERNION, f"{name} has norm {norm:.6f}, expected 1")
    return q / norm


def check_enabled(flag: bool, name: str) -> None:
    if not flag:
        raise Refusal(SENSOR_DISABLED, f"{name} is disabled in this vessel's config")


def check_frame(config: SlamConfig, frame_id: str, expected: str) -> None:
    known = set(config.vessel.frames) | {config.vessel.base_frame}
    if frame_id not in known:
        raise Refusal(UNKNOWN_FRAME, f"frame {frame_id!r} is not among {sorted(known)}")
    if frame_id != expected:
        raise Refusal(UNKNOWN_FRAME, f"frame {frame_id!r} is not the configured {expected!r}")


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
