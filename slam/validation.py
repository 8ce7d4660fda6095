"""Checks that a measurement is well-formed before it may touch the estimator: the reasons and
the checks each sensor module's `validate` is made of, and the stamp check of every kind.

Each failure has its own machine-readable reason so diagnostics can be counted and filtered.
"""

from __future__ import annotations

import dataclasses
import math
import operator
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from slam.config import SlamConfig
from slam.measurements import Measurement

if TYPE_CHECKING:
    from slam.reorder import Watermark


class Refusal(Exception):
    """A measurement the estimator will not use, with a reason code, a human detail and, where
    one field is at fault, its name."""

    def __init__(self, reason: str, detail: str, field: str | None = None) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail
        self.field = field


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
OUT_OF_BOUNDS = "out_of_bounds"
POISON = "poison"
DUPLICATE = "duplicate"
CLOCK_JUMP = "clock_jump"
GPS_RESET = "gps_reset"
SENSOR_FAILURE = "sensor_failure"  # a sensor module failed after an update; the update stands


_SMALL = 64  # elements: up to here plain floats are checked faster than a numpy reduction


def check_finite(name: str, array: np.ndarray) -> None:
    # Every IMU sample passes here several times: a 3-vector as Python floats takes 0.2 us,
    # numpy's reduction in an errstate 2.2 us.
    if array.size <= _SMALL:
        if all(map(math.isfinite, array.ravel().tolist())):
            return
    elif np.isfinite(array).all():
        return
    if np.any(np.isnan(array)):
        raise Refusal(NOT_A_NUMBER, f"{name} contains NaN: {array.tolist()}", name)
    if np.any(np.isinf(array)):
        raise Refusal(INFINITE, f"{name} contains an infinite value: {array.tolist()}", name)


def check_scalar(name: str, value: float) -> None:
    """A finite number (the common case without building an array)."""
    if not math.isfinite(value):
        check_finite(name, np.array([value], dtype=float))


_COMPARISONS = {"ge": operator.ge, "le": operator.le, "gt": operator.gt, "lt": operator.lt}


@cache
def _scalar_bounds(cls: type) -> tuple[tuple[str, tuple[tuple[str, float], ...]], ...]:
    """The bounded scalar fields of a measurement dataclass (`slam.measurements.spec`)."""
    bounded = []
    for field in dataclasses.fields(cls):
        spec = field.metadata.get("spec", {})
        limits = tuple((op, spec[op]) for op in _COMPARISONS if op in spec)
        if limits and spec.get("shape") is None:
            bounded.append((field.name, limits))
    return tuple(bounded)


def check_field_bounds(measurement: Measurement) -> None:
    """The bounds the wire schema enforces on each scalar field, for measurements that never
    crossed the wire (a replay, an in-process front-end)."""
    for name, limits in _scalar_bounds(type(measurement)):
        value = getattr(measurement, name)
        if value is None:
            continue
        check_scalar(name, value)
        for op, limit in limits:
            if not _COMPARISONS[op](value, limit):
                raise Refusal(OUT_OF_BOUNDS, f"{name} {value} is not {op} {limit}", name)


def plainly_within(value, limit: float) -> bool:
    """Whether `value` is a numeric 3-vector no longer than `limit`, so that `check_vector` and
    `check_magnitude` pass it; in Python floats (an IMU sample's two vectors took 12 us through
    them, a third of its cost around the preintegration). False says only that they must run
    (NaN and inf fail here too) and name what is wrong."""
    if type(value) is not np.ndarray or value.shape != (3,) or value.dtype.kind not in "fi":
        return False
    return math.hypot(*value.tolist()) <= limit


def check_vector(name: str, value: np.ndarray | None, size: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (size,):
        raise Refusal(BAD_SHAPE, f"{name} has shape {array.shape}, expected ({size},)", name)
    check_finite(name, array)
    return array


def check_covariance(name: str, value: np.ndarray, size: int) -> np.ndarray:
    """A finite, symmetric, positive-definite `size` x `size` matrix, or a Refusal."""
    matrix = np.asarray(value, dtype=float)
    if matrix.shape != (size, size):
        raise Refusal(
            BAD_SHAPE, f"{name} has shape {matrix.shape}, expected ({size}, {size})", name
        )
    check_finite(name, matrix)
    if not symmetric(matrix):
        raise Refusal(COVARIANCE_NOT_PD, f"{name} is not symmetric", name)
    try:
        np.linalg.cholesky(matrix)
    except np.linalg.LinAlgError:
        eig = np.linalg.eigvalsh(matrix)
        raise Refusal(
            COVARIANCE_NOT_PD, f"{name} is not positive definite (eigenvalues {eig.tolist()})", name
        ) from None
    return matrix


def symmetric(matrices: np.ndarray) -> bool:
    """Symmetric to 1e-6 relative, 1e-9 of the largest entry absolute (np.allclose's rule),
    for one finite matrix or a stack of them."""
    transposed = np.swapaxes(matrices, -1, -2)
    scale = np.maximum(np.abs(matrices).max(axis=(-2, -1), keepdims=True), 1e-300)
    return bool((np.abs(matrices - transposed) <= 1e-9 * scale + 1e-6 * np.abs(transposed)).all())


def sigmas_within(covariances: np.ndarray, bounds) -> bool:
    """The sigmas of one positive-definite covariance, or of a stack, within `bounds`."""
    sigmas = np.sqrt(np.linalg.eigvalsh(covariances))
    return bool(sigmas.min() >= bounds.low and sigmas.max() <= bounds.high)


def check_sigmas(name: str, covariance: np.ndarray, bounds, unit: str) -> None:
    """A covariance (already positive definite) whose sigmas lie within `bounds` (SigmaBounds)."""
    if not sigmas_within(covariance, bounds):
        sigmas = np.sqrt(np.linalg.eigvalsh(covariance))
        raise Refusal(
            COVARIANCE_ABSURD,
            f"{name} sigmas {np.format_float_scientific(sigmas.min(), 3)} to "
            f"{np.format_float_scientific(sigmas.max(), 3)} {unit} outside "
            f"[{bounds.low}, {bounds.high}]",
            name,
        )


def check_magnitude(name: str, vector: np.ndarray, limit: float, unit: str) -> None:
    """A vector no longer than a physical `limit`."""
    magnitude = math.hypot(*np.ravel(vector).tolist())  # scaled: no overflow short of inf
    if magnitude > limit:
        raise Refusal(
            OUT_OF_BOUNDS, f"{name} magnitude {magnitude:.6g} {unit} exceeds {limit} {unit}", name
        )


def check_quaternion(name: str, value: np.ndarray | None) -> np.ndarray:
    q = check_vector(name, value, 4)
    with np.errstate(over="ignore"):
        norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > 1e-3:
        raise Refusal(BAD_QUATERNION, f"{name} has norm {norm:.6f}, expected 1", name)
    return q / norm


def check_enabled(flag: bool, name: str) -> None:
    if not flag:
        raise Refusal(SENSOR_DISABLED, f"{name} is disabled in this vessel's config")


def check_frame(config: SlamConfig, frame_id: str, expected: str) -> None:
    vessel = config.vessel
    if frame_id == expected and (expected in vessel.frames or expected == vessel.base_frame):
        return  # every IMU sample asks: no set of the frames made for it
    known = set(vessel.frames) | {vessel.base_frame}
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
            "stamp",
        )
    ahead = buffer.jump_ahead(measurement.stamp)
    if ahead and not buffer.confirm_jump(measurement.stamp):
        raise Refusal(
            FUTURE_TIMESTAMP,
            f"stamp {measurement.stamp:.3f} is {ahead:.3f} s ahead of the newest capture time "
            f"(more than {config.estimator.max_stamp_jump} s: a clock jump needs "
            f"{config.estimator.jump_confirmations} measurements in a row to agree)",
            "stamp",
        )
    if buffer.is_too_old(measurement.stamp):
        behind = buffer.watermark - measurement.stamp
        raise Refusal(
            TOO_OLD,
            f"stamp {measurement.stamp:.3f} is {behind:.3f} s behind the newest measurement "
            f"(lag {config.estimator.lag} s)",
            "stamp",
        )
