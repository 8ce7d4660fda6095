"""Fuzz: thousands of malformed inputs among valid traffic never raise, never leave a non-finite
state and never change the estimate (seeded, so a failure reproduces)."""

import dataclasses

import numpy as np
import pytest

from slam.estimator import Estimator
from slam.measurements import FeatureArray, ImuSample
from slam.sensors.features import _plainly_valid, _validate_feature
from slam.validation import Refusal
from tests import fuzz
from tests.factories import simulate, vessel
from transport.tools.simulate import load_scenario
from transport.wire.schema import SchemaError, decode_input, to_measurements

ESTIMATOR_CASES = 10_000
WIRE_CASES = 3_000


@pytest.fixture(scope="module")
def harbor():
    """70 s of the three-docks harbor (IMU, AHRS, GPS, LiDAR docks) and its clean estimate."""
    scenario = load_scenario("thesis-three-docks")
    scenario = scenario.model_copy(update={"legs": scenario.legs[:2]})
    run = simulate(scenario)
    clean = _estimate(run.measurements)
    return run, clean


def _estimate(stream) -> Estimator:
    estimator = Estimator(vessel())
    for measurement in stream:
        estimator.add(measurement)
    estimator.flush()
    return estimator


def _state(estimator: Estimator):
    trajectory = np.array([pose.matrix() for _, pose in estimator.trajectory()])
    landmarks = {i: position for i, (position, _) in estimator.mapped_landmarks().items()}
    return trajectory, landmarks


def test_ten_thousand_malformed_measurements_change_nothing(harbor):
    run, clean = harbor
    rng = np.random.default_rng(20261215)
    measurements = run.measurements
    # After the start: before it, a malformed fix is outvoted rather than refused (gps.py).
    start = next(i for i, m in enumerate(measurements) if m.stamp > clean.keyframe_time(0) + 1)
    picks = np.sort(rng.integers(start, len(measurements), ESTIMATOR_CASES))
    stream, bad = [], []
    cursor = 0
    for pick in picks:
        stream.extend(measurements[cursor : pick + 1])
        cursor = pick + 1
        bad.append(fuzz.malformed(rng, measurements[pick]))
        stream.append(bad[-1])
    stream.extend(measurements[cursor:])
    fuzzed = _estimate(stream)

    refused = [d for d in fuzzed.ledger.decisions if not d.accepted]
    assert len(refused) == ESTIMATOR_CASES + sum(
        1 for d in clean.ledger.decisions if not d.accepted
    )
    assert "poison" not in fuzzed.ledger.refusals
    trajectory, landmarks = _state(fuzzed)
    clean_trajectory, clean_landmarks = _state(clean)
    assert np.isfinite(trajectory).all()
    np.testing.assert_array_equal(trajectory, clean_trajectory)
    assert landmarks.keys() == clean_landmarks.keys()
    for i, position in landmarks.items():
        np.testing.assert_array_equal(position, clean_landmarks[i])


def test_malformed_payloads_are_refused_by_the_schema(harbor):
    """Wrong types, numeric strings, non-finite JSON, truncation, bytes that are not UTF-8, deep
    nesting: each payload is refused with a named field, or decodes to a measurement that the
    estimator refuses."""
    run, _ = harbor
    rng = np.random.default_rng(7)
    estimator = Estimator(vessel())
    samples = [m for m in run.measurements if not isinstance(m, ImuSample)][:200]
    samples += [m for m in run.measurements if isinstance(m, ImuSample)][:200]
    outcomes = {"schema": 0, "estimator": 0}
    for _ in range(WIRE_CASES):
        measurement = samples[int(rng.integers(len(samples)))]
        payload = fuzz.malformed_payload(rng, measurement)
        try:
            message = decode_input(payload)
        except SchemaError as error:
            assert error.field
            outcomes["schema"] += 1
            continue
        decisions = [estimator.add(m) for m in to_measurements(message)]
        assert not all(d.accepted for d in decisions), payload[:200]
        outcomes["estimator"] += 1
    assert outcomes["schema"] > 0.9 * WIRE_CASES


def test_frame_checks_at_once_pass_nothing_the_feature_checks_refuse(harbor):
    """A frame's features are checked at once (`_plainly_valid`) before one by one: it must
    pass every clean frame and no frame with a feature the one-by-one checks refuse."""
    run, _ = harbor
    config = vessel()
    frames = [m for m in run.measurements if isinstance(m, FeatureArray) and m.features]
    rng = np.random.default_rng(7)
    near_edges = (
        lambda f, _: dataclasses.replace(f, confidence=1.0 + 1e-12),
        lambda f, d: dataclasses.replace(
            f, covariance=np.diag([d.sigma_bounds.low**2 * (1 - 1e-6), 0.01, 0.01])
        ),
        lambda f, _: dataclasses.replace(
            f, covariance=f.covariance + np.triu(np.full((3, 3), 1e-5))
        ),
        lambda f, d: dataclasses.replace(f, position=np.array([d.max_range * (1 + 1e-9), 0, 0])),
    )
    refused = 0
    for array in frames[:400]:
        detector = config.detectors[array.detector]
        assert _plainly_valid(detector, array.features)
        broken = [fuzz.malformed(rng, array)]
        feature = array.features[0]
        broken += [
            dataclasses.replace(array, features=(edge(feature, detector), *array.features[1:]))
            for edge in near_edges
        ]
        for bad in broken:
            try:
                for i, f in enumerate(bad.features):
                    _validate_feature(detector, f"features[{i}]", f)
            except Refusal:
                refused += 1
                assert not _plainly_valid(detector, bad.features)
    assert refused > 1000
