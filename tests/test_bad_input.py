"""Malformed or unexpected measurements are refused with distinct reasons; state is unchanged."""

import dataclasses

import numpy as np
import pytest

from slam import validation as v
from slam.estimator import Estimator
from slam.measurements import GpsFix, ImuSample
from tests.factories import scenario, simulate, vessel


@pytest.fixture(scope="module")
def warmed_up():
    """An estimator 40 s into a run, with the next good measurements to try to spoil."""
    run = simulate(scenario(legs=scenario().legs[:2]))
    estimator = Estimator(vessel())
    cut = next(i for i, m in enumerate(run.measurements) if m.stamp > run.scenario.start_time + 40)
    for measurement in run.measurements[:cut]:
        estimator.add(measurement)
    fix = next(m for m in run.measurements[cut:] if isinstance(m, GpsFix))
    imu = next(m for m in run.measurements[cut:] if isinstance(m, ImuSample))
    return estimator, fix, imu


def _snapshot(estimator: Estimator):
    return (
        estimator.num_keyframes,
        len(estimator.pending()),
        [p.translation().tolist() for _, p in estimator.trajectory()],
    )


CASES = [
    ("gps", {"latitude_deg": float("nan")}, v.NOT_A_NUMBER),
    ("gps", {"covariance": np.diag([1.0, 1.0, np.inf])}, v.INFINITE),
    (
        "gps",
        {"covariance": np.array([[1.0, 2.0, 0], [2.0, 1.0, 0], [0, 0, 1.0]])},
        v.COVARIANCE_NOT_PD,
    ),
    ("gps", {"covariance": np.diag([1.0, -1.0, 1.0])}, v.COVARIANCE_NOT_PD),
    ("gps", {"covariance": None}, v.COVARIANCE_MISSING),
    ("gps", {"covariance": np.eye(3) * 1e6}, v.COVARIANCE_ABSURD),
    ("gps", {"frame_id": "mast_top"}, v.UNKNOWN_FRAME),
    ("gps", {"fix_type": 0}, v.FIX_QUALITY),
    ("gps", {"stamp_offset": -5.0}, v.TOO_OLD),
    ("imu", {"accel": np.array([0.0, np.nan, 9.8])}, v.NOT_A_NUMBER),
    ("imu", {"gyro": np.array([0.0, -np.inf, 0.0])}, v.INFINITE),
    ("imu", {"stamp": float("nan")}, v.NOT_A_NUMBER),
    ("imu", {"gyro": np.zeros(2)}, v.BAD_SHAPE),
    ("imu", {"frame_id": "camera_link"}, v.UNKNOWN_FRAME),
    ("imu", {"stamp_offset": -3.0}, v.TOO_OLD),
]


@pytest.mark.parametrize(("kind", "change", "reason"), CASES)
def test_refused_with_reason_and_state_unchanged(warmed_up, kind, change, reason):
    estimator, fix, imu = warmed_up
    good = fix if kind == "gps" else imu
    change = dict(change)
    stamp = change.pop("stamp", good.stamp + change.pop("stamp_offset", 0.0))
    bad = dataclasses.replace(good, stamp=stamp, **change)
    before = _snapshot(estimator)
    decision = estimator.add(bad)
    assert not decision.accepted
    assert decision.reason == reason
    assert decision.detail
    assert _snapshot(estimator) == before


def test_future_timestamp_refused(warmed_up):
    estimator, fix, _ = warmed_up
    decision = estimator.add(fix, received_at=fix.stamp - 10.0)
    assert decision.reason == v.FUTURE_TIMESTAMP


def test_required_categories_are_refused_and_counted_apart(warmed_up):
    """NaN, infinity, a covariance that is not positive definite, an unknown frame and a stale
    stamp each reach status under their own reason."""
    estimator, fix, imu = warmed_up
    required = [v.NOT_A_NUMBER, v.INFINITE, v.COVARIANCE_NOT_PD, v.UNKNOWN_FRAME, v.TOO_OLD]
    for reason in required:
        before = estimator.status()["refusals"].get(reason, 0)
        kind, change, _ = next(case for case in CASES if case[2] == reason)
        good = fix if kind == "gps" else imu
        change = dict(change)
        stamp = change.pop("stamp", good.stamp + change.pop("stamp_offset", 0.0))
        estimator.add(dataclasses.replace(good, stamp=stamp, **change))
        after = estimator.status()["refusals"]
        assert after[reason] == before + 1
        assert sum(after.values()) == sum(estimator.refusals.values())
