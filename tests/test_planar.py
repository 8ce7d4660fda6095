"""Planar detections are first class: twist odometry and a radar-like planar target list, no IMU,
AHRS or GPS. It used to crash (`LinAlgError: Singular matrix` in association) after the graph
blew up (roll 87-102 deg, z to 1e81 m); where it did not, it ended with roll 178 deg."""

import numpy as np
import pytest

from frontends.sim.scenario import OdometrySim
from slam.estimator import Estimator
from slam.measurements import FeatureArray
from tests.factories import as_radar, radar_config, simulate
from transport.tools.simulate import load_scenario

pytestmark = pytest.mark.slow  # a 200 s buoy survey, twice the quick loop's budget for one file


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
    config = radar_config()
    estimator = Estimator(config)
    for measurement in run.measurements:
        if isinstance(measurement, FeatureArray):
            measurement = as_radar(measurement)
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
