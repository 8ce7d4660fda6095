"""Checkpoints: the estimator pickled mid-run goes on exactly as the uninterrupted one, and a
torn or foreign checkpoint is passed over for the one before."""

import pickle

import numpy as np
import pytest

from slam.estimator import Estimator
from slam.measurements import FeatureArray
from tests.factories import as_radar, radar_config, scenario, simulate, vessel, with_estimator
from transport.service.checkpoint import checkpoint_paths, load_checkpoint, write_checkpoint
from transport.tools.simulate import load_scenario


def _feed(estimator: Estimator, measurements) -> Estimator:
    for measurement in measurements:
        estimator.add(measurement)
    return estimator


def _final(estimator: Estimator) -> tuple[np.ndarray, dict]:
    estimator.flush()
    trajectory = np.array([pose.translation() for _, pose in estimator.trajectory()])
    return trajectory, {k: mean for k, (mean, _) in estimator.mapped_landmarks().items()}


def _radar_run():
    """Odometry and a planar radar, no IMU (CustomFactors, level priors), a 30 s window (the
    summary's linear factors) among three docks."""
    docks = load_scenario("thesis-three-docks")
    docks = docks.model_copy(
        update={"odometry": docks.odometry.model_copy(update={"enabled": True})}
    )
    run = simulate(docks)
    config = with_estimator(radar_config(), window=30.0)
    stream = [as_radar(m) if isinstance(m, FeatureArray) else m for m in run.measurements]
    return config, stream


def _navigation_run():
    return vessel(), simulate(scenario()).measurements


@pytest.mark.slow
@pytest.mark.parametrize("make", [_navigation_run, _radar_run], ids=["imu-gps", "radar-window"])
def test_estimator_pickled_mid_run_goes_on_as_uninterrupted(make):
    config, stream = make()
    whole_trajectory, whole_map = _final(_feed(Estimator(config), stream))
    half = len(stream) // 2
    resumed = pickle.loads(pickle.dumps(_feed(Estimator(config), stream[:half])))
    trajectory, landmarks = _final(_feed(resumed, stream[half:]))
    assert trajectory.shape == whole_trajectory.shape
    assert np.abs(trajectory - whole_trajectory).max() < 1e-6  # m
    assert landmarks.keys() == whole_map.keys()
    for key, mean in whole_map.items():
        assert np.linalg.norm(landmarks[key] - mean) < 1e-6


def test_torn_foreign_or_ahead_checkpoints_are_passed_over(tmp_path):
    config, stream = vessel(), simulate(scenario()).measurements[:3000]
    estimator = _feed(Estimator(config), stream[:2000])
    write_checkpoint(tmp_path, estimator, taken=2000)
    _feed(estimator, stream[2000:])
    write_checkpoint(tmp_path, estimator, taken=3000)
    assert load_checkpoint(tmp_path, config, recorded=3000).taken == 3000
    assert load_checkpoint(tmp_path, config, recorded=2500).taken == 2000, "past the recording"
    newest = checkpoint_paths(tmp_path)[-1]
    newest.write_bytes(newest.read_bytes()[:-100])  # torn
    restored = load_checkpoint(tmp_path, config, recorded=3000)
    assert restored.taken == 2000 and restored.estimator.num_keyframes > 0
    other = config.model_copy(
        update={"estimator": config.estimator.model_copy(update={"lag": 2.0})}
    )
    assert load_checkpoint(tmp_path, other, recorded=3000) is None, "another configuration"
