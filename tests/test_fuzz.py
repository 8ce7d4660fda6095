"""Fuzz: thousands of malformed inputs among valid traffic never raise, never leave a non-finite
state and never change the estimate (seeded, so a failure reproduces)."""

import numpy as np
import pytest

from slam.estimator import Estimator
from slam.measurements import ImuSample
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
