"""Every sensor set of docs/estimator.md starts from its own data as early as that data allows
and is scored against the simulator's truth: one case per set (tests/sensor_sets.py)."""

import pytest

from tests.factories import errors
from tests.sensor_sets import SETS, relative_drift, run_set, start_delay

pytestmark = pytest.mark.slow  # nine simulated runs of 100 s


@pytest.mark.parametrize("sensor_set", SETS, ids=lambda s: s.name)
def test_sensor_set_starts_early_and_tracks_the_truth(sensor_set):
    run, estimator = run_set(sensor_set)
    status = estimator.status()
    assert status["initialized"] and status["waiting_for"] is None
    assert "poison" not in estimator.ledger.refusals
    assert start_delay(sensor_set, run, estimator) <= sensor_set.max_start_s
    if "gps" in sensor_set.sensors:
        result = errors(estimator, run)
        assert result.horizontal_rmse < sensor_set.max_rmse
        assert result.rms_yaw_deg < sensor_set.max_yaw_deg
    else:
        assert relative_drift(run, estimator) < sensor_set.max_drift
    if sensor_set.detections:
        # Most of the field is seen, and an object is one landmark.
        objects = len(run.scenario.objects)
        static = status["landmarks"].get("static", 0)
        assert 0.8 * objects <= static <= sensor_set.max_landmarks * objects
