"""Seeded mutators for the fuzz suite: malformed variants of valid measurements (estimator level)
and of their wire payloads (schema level). Every variant is malformed beyond doubt (outside the
physical bounds, non-finite, not positive definite, wrongly typed, stamped far off), so none may
change the estimate."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from slam.measurements import Attitude, FeatureArray, GpsFix, ImuSample, Odometry
from transport.wire.schema import encode, from_measurement, from_measurements

EXTREMES = (1e30, -1e30, 1e308, -1e308, 1.8e308, float("nan"), float("inf"), -float("inf"))
BAD_SIGMAS = (1e-30, 5e-324, 1e300, 1.8e308, 0.0, -1.0)
STAMP_SHIFTS = (3600.0, 86400.0 * 7 * 1024, -3600.0, 1e6, -1e6, 30.0, float("nan"))


def _vector_extreme(rng: np.random.Generator, value: np.ndarray) -> np.ndarray:
    out = np.array(value, dtype=float)
    out[rng.integers(out.size)] = rng.choice(EXTREMES)
    return out


def _covariance_extreme(rng: np.random.Generator, size: int) -> np.ndarray:
    choice = rng.integers(4)
    if choice == 0:  # one absurd sigma
        diagonal = np.full(size, 0.01)
        diagonal[rng.integers(size)] = rng.choice(BAD_SIGMAS)
        return np.diag(diagonal)
    if choice == 1:  # one absurd entry (neither symmetric nor positive definite)
        matrix = np.eye(size) * 0.01
        matrix[rng.integers(size), rng.integers(size)] = rng.choice(EXTREMES)
        return matrix
    if choice == 2:  # indefinite
        return np.diag(np.r_[-1.0, np.ones(size - 1)])
    return np.full((size, size), rng.choice(EXTREMES))


def _mutate_imu(rng, sample: ImuSample) -> ImuSample:
    field = str(rng.choice(["accel", "gyro"]))
    return dataclasses.replace(sample, **{field: _vector_extreme(rng, getattr(sample, field))})


def _mutate_gps(rng, fix: GpsFix) -> GpsFix:
    choice = rng.integers(4)
    if choice == 0:
        return dataclasses.replace(fix, covariance=_covariance_extreme(rng, 3))
    if choice == 1:  # across the planet, or non-finite
        return dataclasses.replace(fix, latitude_deg=float(rng.choice([-fix.latitude_deg, np.nan])))
    if choice == 2:
        shift = float(rng.choice([1.0, -2.0]))
        return dataclasses.replace(fix, longitude_deg=fix.longitude_deg + shift)
    return dataclasses.replace(fix, altitude_m=float(rng.choice(EXTREMES)))


def _mutate_attitude(rng, attitude: Attitude) -> Attitude:
    if rng.integers(2):
        return dataclasses.replace(attitude, covariance=_covariance_extreme(rng, 3))
    return dataclasses.replace(
        attitude, quaternion_xyzw=_vector_extreme(rng, attitude.quaternion_xyzw)
    )


def _mutate_odometry(rng, odometry: Odometry) -> Odometry:
    if odometry.position is not None and rng.integers(2):
        return dataclasses.replace(odometry, pose_covariance=_covariance_extreme(rng, 6))
    if odometry.linear_velocity is not None:
        return dataclasses.replace(
            odometry, linear_velocity=_vector_extreme(rng, odometry.linear_velocity)
        )
    return dataclasses.replace(odometry, position=_vector_extreme(rng, odometry.position))


def _mutate_features(rng, array: FeatureArray) -> FeatureArray:
    if not array.features:
        return dataclasses.replace(array, frame_id="mast_top")
    features = list(array.features)
    i = int(rng.integers(len(features)))
    feature = features[i]
    choice = rng.integers(4)
    if choice == 0:
        feature = dataclasses.replace(feature, covariance=_covariance_extreme(rng, 3))
    elif choice == 1:
        feature = dataclasses.replace(feature, position=_vector_extreme(rng, feature.position))
    elif choice == 2:
        extent = np.array([rng.choice([1e30, -5.0, 1e4]), 2.0, 1.0])
        feature = dataclasses.replace(feature, extent=extent)
    else:
        velocity = np.array([rng.choice(EXTREMES), 0.0, 0.0])
        feature = dataclasses.replace(feature, velocity=velocity)
    features[i] = feature
    return dataclasses.replace(array, features=tuple(features))


MUTATORS = {
    ImuSample: _mutate_imu,
    GpsFix: _mutate_gps,
    Attitude: _mutate_attitude,
    Odometry: _mutate_odometry,
    FeatureArray: _mutate_features,
}


def malformed(rng: np.random.Generator, measurement):
    """A malformed variant of `measurement`: its stamp far off, or a field broken."""
    if rng.random() < 0.2:
        shift = float(rng.choice(STAMP_SHIFTS))
        return dataclasses.replace(measurement, stamp=measurement.stamp + shift)
    return MUTATORS[type(measurement)](rng, measurement)


# ---------------------------------------------------------------- wire level


def _payload(measurement) -> dict:
    if isinstance(measurement, ImuSample):
        return json.loads(encode(from_measurements([measurement])))
    return json.loads(encode(from_measurement(measurement)))


def _leaves(node, path=()):
    """(path, value) of every number, bool and string in a parsed payload."""
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _leaves(value, (*path, key))
    elif isinstance(node, list):
        for index, value in enumerate(node):
            yield from _leaves(value, (*path, index))
    else:
        yield path, node


def _set(node, path, value):
    for step in path[:-1]:
        node = node[step]
    node[path[-1]] = value


WRONG_TYPES = ("1e308", "1.0", "yes", True, False, [], {}, "NaN", "Infinity")


def malformed_payload(rng: np.random.Generator, measurement) -> bytes:
    """A wire payload of `measurement` broken as a fuzzer would: a wrong type where a number or
    bool belongs, non-finite JSON, truncation, bytes that are not UTF-8, deep nesting, size."""
    payload = _payload(measurement)
    choice = rng.integers(6)
    if choice <= 1:
        leaves = [(p, v) for p, v in _leaves(payload) if p != ("schema",)]
        path, value = leaves[int(rng.integers(len(leaves)))]
        wrong = [w for w in WRONG_TYPES if type(w) is not type(value)]
        _set(payload, path, wrong[int(rng.integers(len(wrong)))])
        return json.dumps(payload).encode()
    text = json.dumps(payload)
    if choice == 2:
        return text.replace("0.", "Infinity", 1).encode() if "0." in text else b"-Infinity"
    if choice == 3:
        return text[: int(rng.integers(1, len(text)))].encode()
    if choice == 4:
        return b"\xff\xfe" + text.encode()[2:]
    return ('{"schema":' * 200 + '"x"' + "}" * 200).encode()
