"""Every sensor set starts from its own data as early as it allows, and says what it waits for;
a recording that can never start the estimator is an error with the reason."""

import re

import numpy as np
import pytest

from frontends.sim.scenario import Leg
from slam.errors import SlamError
from slam.estimator import Estimator
from slam.evaluation import interpolate_poses
from slam.measurements import Attitude, FeatureArray, GpsFix, ImuSample
from tests.factories import errors, scenario, simulate, truth_frame, vessel, with_sensors
from transport.tools.replay import run_recording
from transport.wire.recording import write_measurements


def _config(**sections):
    return with_sensors(vessel(), **sections)


def _raw_rmse(run, fixes) -> float:
    """Horizontal RMSE of the fixes themselves against the true track."""
    truth, _ = interpolate_poses(
        np.array(run.truth_times), run.truth_poses, np.array([f.stamp for f in fixes])
    )
    frame = truth_frame(run)
    measured = np.array(
        [frame.to_map(f.latitude_deg, f.longitude_deg, f.altitude_m) for f in fixes]
    )
    return float(np.sqrt(np.mean(np.sum((measured[:, :2] - truth[:, :2]) ** 2, axis=1))))


def _feed(estimator: Estimator, measurements) -> list[tuple[float, str | None]]:
    """(stamp, waiting_for) after each measurement."""
    seen = []
    for measurement in measurements:
        estimator.add(measurement)
        seen.append((measurement.stamp, estimator.status()["waiting_for"]))
    return seen


def test_gps_only_recording_with_an_imu_enabled_vessel_starts_and_says_what_it_waited_for():
    """It used to end with 0 keyframes, 0 refusals and exit 0, every fix still queued."""
    run = simulate(scenario(legs=scenario().legs[:2]))
    fixes = [m for m in run.measurements if isinstance(m, GpsFix)]
    estimator = Estimator(vessel())
    seen = _feed(estimator, fixes)
    estimator.flush()
    assert seen[30][1] == "waiting for gravity: 0 of 20 IMU samples"  # past the lag
    wait = vessel().estimator.initialization.gps_wait
    assert estimator.keyframe_time(0) <= fixes[0].stamp + wait + 0.2
    assert errors(estimator, run).horizontal_rmse < _raw_rmse(run, fixes)


def test_gps_only_vessel_starts_at_the_first_fix():
    run = simulate(scenario(legs=scenario().legs[:2]))
    fixes = [m for m in run.measurements if isinstance(m, GpsFix)]
    estimator = Estimator(_config(imu=False, attitude=False, odometry=False))
    _feed(estimator, fixes)
    estimator.flush()
    assert estimator.keyframe_time(0) == fixes[0].stamp
    # No worse than its own input (it was 33% worse on a real survey log): here 0.68 vs 1.48 m.
    assert errors(estimator, run).horizontal_rmse < 0.6 * _raw_rmse(run, fixes)


def test_a_static_receiver_without_heading_starts_with_yaw_unknown():
    """IMU and GPS at rest, no AHRS, no receiver heading: it never initialized, and said nothing."""
    run = simulate(scenario(legs=[Leg(duration=30, speed=0.0)]))
    inputs = [m for m in run.measurements if not isinstance(m, Attitude)]
    estimator = Estimator(vessel())
    seen = _feed(estimator, inputs)
    before = [waiting for stamp, waiting in seen if waiting and "heading" in waiting]
    assert before
    assert re.fullmatch(
        r"waiting for heading: \d+\.\d of \d+\.\d m travelled, or a heading source", before[-1]
    )
    estimator.flush()
    start = estimator.keyframe_time(0)
    wait = vessel().estimator.initialization.gps_wait
    assert start <= run.measurements[0].stamp + wait + 0.2
    assert errors(estimator, run).horizontal_rmse < 1.0


def test_a_recording_that_can_never_start_is_an_error(tmp_path):
    run = simulate(scenario(legs=scenario().legs[:1]))
    frames = [m for m in run.measurements if isinstance(m, FeatureArray)]
    imu = [m for m in run.measurements if isinstance(m, ImuSample)][:10]
    path = tmp_path / "recording.jsonl"
    write_measurements(path, "nautilus", [*imu, *frames])
    config = _config(gps=False)
    with pytest.raises(SlamError, match=r"never started \(waiting for gravity: 10 of 20"):
        run_recording(path, config)
    assert np.isfinite(run.measurements[0].stamp)
