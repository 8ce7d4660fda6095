"""Planar detections are first class: twist odometry and a radar-like planar target list, no IMU,
AHRS or GPS. It used to crash (`LinAlgError: Singular matrix` in association) after the graph
blew up (roll 87-102 deg, z to 1e81 m); where it did not, it ended with roll 178 deg."""

import dataclasses

import numpy as np
import pytest

from frontends.sim.scenario import OdometrySim
from slam.config import DetectorConfig, FrameTransform
from slam.estimator import Estimator
from slam.measurements import FeatureArray
from tests.factories import simulate, vessel
from transport.tools.simulate import load_scenario

RADAR_HEIGHT = 2.0  # m above base_link

pytestmark = pytest.mark.slow  # a 200 s buoy survey, twice the quick loop's budget for one file


def _radar_config():
    config = vessel()
    frames = {**config.vessel.frames, "radar": FrameTransform(translation=(0.0, 0.0, RADAR_HEIGHT))}
    off = {"enabled": False}
    return config.model_copy(
        update={
            "vessel": config.vessel.model_copy(update={"frames": frames}),
            "imu": config.imu.model_copy(update=off),
            "attitude": config.attitude.model_copy(update=off),
            "gps": config.gps.model_copy(update=off),
            "detectors": {
                "radar": DetectorConfig(frame_id="radar", planar=True, noise_floor_sigma=0.3)
            },
        }
    )


def _as_radar(config, array: FeatureArray) -> FeatureArray:
    """The camera's detections as a level radar at the mast would report them: x, y in its own
    (base_link-aligned) frame, no height."""
    mount = vessel().vessel.frames[array.frame_id]
    rotation = _rotation(mount.rotation_xyzw)
    features = []
    for feature in array.features:
        body = rotation @ np.asarray(feature.position) + np.asarray(mount.translation)
        covariance = rotation @ np.asarray(feature.covariance) @ rotation.T
        covariance[2, :], covariance[:, 2] = 0.0, 0.0
        covariance[2, 2] = 1.0
        position = np.array([body[0], body[1], 0.0])
        features.append(dataclasses.replace(feature, position=position, covariance=covariance))
    return FeatureArray(array.stamp, "radar", "radar", tuple(features), planar=True)


def _rotation(xyzw) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(xyzw).as_matrix()


@pytest.fixture(scope="module")
def radar_run():
    scenario = load_scenario("cluttered-buoys")
    scenario = scenario.model_copy(
        update={
            "odometry": OdometrySim(enabled=True),
            "gps": scenario.gps.model_copy(update={"enabled": False}),
            "attitude": scenario.attitude.model_copy(update={"enabled": False}),
        }
    )
    run = simulate(scenario)
    config = _radar_config()
    estimator = Estimator(config)
    for measurement in run.measurements:
        if isinstance(measurement, FeatureArray):
            measurement = _as_radar(config, measurement)
        estimator.add(measurement)
    estimator.flush()
    return run, estimator


def test_planar_targets_cannot_tilt_the_vessel(radar_run):
    _, estimator = radar_run
    assert estimator.status()["mode"] == "features+odometry"
    poses = [pose for _, pose in estimator.trajectory()]
    roll = np.degrees([abs(p.rotation().roll()) for p in poses])
    pitch = np.degrees([abs(p.rotation().pitch()) for p in poses])
    height = np.array([abs(p.translation()[2]) for p in poses])
    # The simulated waves roll the hull by 3 deg and pitch it by 1.5 deg; it was 87-180 deg.
    assert roll.max() < 6.0 and pitch.max() < 6.0 and height.max() < 1.0
    assert "poison" not in estimator.ledger.refusals


def test_planar_targets_map_the_buoys(radar_run):
    run, estimator = radar_run
    mapped = estimator.mapped_landmarks()
    buoys = [o for o in run.scenario.objects if o.object_class == "buoy"]
    # The map starts at the first pose: compare in that frame, by the start's true pose.
    start = run.truth_poses[0]
    found = 0
    for buoy in buoys:
        local = start.transformTo(np.asarray(buoy.position))
        near = [np.linalg.norm(p[:2] - local[:2]) for p, _ in mapped.values()]
        found += bool(near) and min(near) < 1.5
    assert found >= 0.9 * len(buoys)
    assert len(mapped) <= len(buoys) * 1.02 + 1
