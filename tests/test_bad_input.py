"""Malformed or unexpected measurements are refused with distinct reasons; state is unchanged."""

import dataclasses

import numpy as np
import pytest

from slam import validation as v
from slam.estimator import Estimator
from slam.measurements import Attitude, GpsFix, ImuSample
from slam.sensors.attitude import AttitudeSensor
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
    # Physical bounds (a fuzzer's first finds: alive but dead, or an indeterminate system).
    ("imu", {"accel": np.array([1e30, 0.0, 9.8])}, v.OUT_OF_BOUNDS),
    ("imu", {"gyro": np.array([0.0, 0.0, 1e308])}, v.OUT_OF_BOUNDS),
    ("imu", {"accel": np.array([0.0, 0.0, 170.0])}, v.OUT_OF_BOUNDS),  # 17 g
    ("gps", {"altitude_m": 1e30}, v.OUT_OF_BOUNDS),
    ("gps", {"covariance": np.eye(3) * 1e-30}, v.COVARIANCE_ABSURD),
    # A receiver time glitch (GPS week rollover): never allowed to move the clock.
    ("gps", {"stamp_offset": 3600.0}, v.FUTURE_TIMESTAMP),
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
        assert sum(after.values()) == sum(estimator.ledger.refusals.values())


def test_refusal_names_the_field(warmed_up):
    estimator, _, imu = warmed_up
    decision = estimator.add(dataclasses.replace(imu, gyro=np.array([0.0, 0.0, 1e308])))
    assert decision.extra["field"] == "gyro"
    assert "35.0 rad/s" in decision.detail


def test_a_fix_from_the_future_does_not_stop_what_follows():
    """One fix stamped an hour ahead, with no receive time to compare: refused, and every later
    measurement still accepted (it used to take the clock with it: 4,074 refused as too old)."""
    run = simulate(scenario(legs=scenario().legs[:2]))
    clean, glitched = Estimator(vessel()), Estimator(vessel())
    fixes = [i for i, m in enumerate(run.measurements) if isinstance(m, GpsFix)]
    glitch_at = fixes[len(fixes) // 2]
    for i, measurement in enumerate(run.measurements):
        clean.add(measurement)
        glitched.add(measurement)
        if i == glitch_at:
            future = dataclasses.replace(measurement, stamp=measurement.stamp + 3600.0)
            assert glitched.add(future).reason == v.FUTURE_TIMESTAMP
    clean.flush()
    glitched.flush()
    assert dict(glitched.ledger.refusals) == {
        **clean.ledger.refusals,
        v.FUTURE_TIMESTAMP: 1,
    }
    assert [s for s, _ in glitched.trajectory()] == [s for s, _ in clean.trajectory()]


def test_a_real_clock_change_is_followed_once_confirmed():
    """Every sensor's clock jumps 600 s ahead together: the first measurements on the new time
    base are refused until enough agree, then the estimator follows and says so."""
    run = simulate(scenario(legs=scenario().legs[:2]))
    config = vessel()
    estimator = Estimator(config)
    half = len(run.measurements) // 2
    for measurement in run.measurements[:half]:
        estimator.add(measurement)
    shifted = [dataclasses.replace(m, stamp=m.stamp + 600.0) for m in run.measurements[half:]]
    decisions = [estimator.add(m) for m in shifted]
    estimator.flush()
    confirmations = config.estimator.jump_confirmations
    assert [d.reason for d in decisions[: confirmations - 1]] == [v.FUTURE_TIMESTAMP] * (
        confirmations - 1
    )
    assert all(d.accepted for d in decisions[confirmations - 1 :])
    assert estimator.ledger.refusals[v.CLOCK_JUMP] == 1
    assert estimator.keyframe_time(-1) > shifted[-1].stamp - 2.0


class _FaultyAttitude(AttitudeSensor):
    """An AHRS module with a bug that one message triggers (the estimator cannot know which
    input will break which sensor; it must contain whatever does)."""

    def __init__(self, *args, fault_at: float) -> None:
        super().__init__(*args)
        self.fault_at = fault_at

    def process(self, attitude, context) -> None:
        if attitude.stamp == self.fault_at:
            raise np.linalg.LinAlgError("Singular matrix")
        super().process(attitude, context)


def test_a_message_that_breaks_processing_is_refused_as_poison_and_rolled_back():
    run = simulate(scenario(legs=scenario().legs[:2]))
    attitudes = [m for m in run.measurements if isinstance(m, Attitude)]
    poison = attitudes[len(attitudes) // 2]
    clean, poisoned = Estimator(vessel()), Estimator(vessel())
    poisoned.sensors[Attitude] = _FaultyAttitude(
        poisoned.config, poisoned.frames, poisoned.graph, fault_at=poison.stamp
    )
    for measurement in run.measurements:
        poisoned.add(measurement)
        if measurement is not poison:
            clean.add(measurement)
    for estimator in (clean, poisoned):
        estimator.flush()
    refused = [d for d in poisoned.ledger.decisions if d.reason == v.POISON]
    assert [(d.stamp, d.kind) for d in refused] == [(poison.stamp, "attitude")]
    assert "LinAlgError: Singular matrix" in refused[0].detail
    assert poisoned.num_keyframes == clean.num_keyframes
    for (_, a), (_, b) in zip(poisoned.trajectory(), clean.trajectory(), strict=True):
        assert np.linalg.norm(a.translation() - b.translation()) < 0.05
