"""Every sensor set of docs/estimator.md starts from its own data as early as that data allows
and is scored against the simulator's truth: one case per set.

Sets with GPS are scored in the map frame (their fixes tie it to WGS84); sets without it start
the map at their first pose, so their trajectory is compared with the truth after aligning the
first poses, and held to a fraction of the distance travelled."""

from dataclasses import dataclass

import gtsam
import numpy as np
import pytest

from frontends.sim.scenario import OdometrySim
from slam.estimator import Estimator
from slam.evaluation import interpolate_poses
from slam.measurements import FeatureArray, GpsFix
from tests.factories import as_radar, errors, radar_config, simulate, vessel, with_sensors
from transport.tools.simulate import load_scenario

pytestmark = pytest.mark.slow  # nine simulated runs of 100 s


@dataclass(frozen=True)
class SensorSet:
    name: str
    sensors: tuple[str, ...]  # among gps, heading, imu, attitude, odometry
    detections: bool = False
    max_start_s: float = 1.0  # after the first measurement the set needs
    max_rmse: float = 1.0  # m, horizontal, with GPS
    max_drift: float = 0.03  # of the distance travelled, without GPS
    max_yaw_deg: float = 5.0  # RMS
    max_landmarks: float = 1.05  # per object in the field


SETS = [
    SensorSet("gps", ("gps",), max_yaw_deg=20.0),
    SensorSet("gps+heading", ("gps", "heading"), max_yaw_deg=2.0),
    SensorSet("gps+imu", ("gps", "imu"), max_start_s=4.0),  # its course, as below
    SensorSet("gps+imu+ahrs", ("gps", "imu", "attitude"), max_yaw_deg=2.0),
    SensorSet("odometry", ("odometry",), max_drift=0.03),
    SensorSet("odometry+planar", ("odometry",), detections=True, max_drift=0.02),
    SensorSet("odometry+3d", ("odometry",), detections=True, max_drift=0.02),
    # Its start knows no velocity: buoys placed in the first seconds are placed again once the
    # landmarks fixed it, and merging takes back only those it can tell are one (48 -> 38).
    SensorSet(
        "imu+detections", ("imu", "attitude"), detections=True, max_drift=0.03, max_landmarks=1.35
    ),
    # Without a heading source a vessel that measures its motion waits for its course: 2 m.
    SensorSet("gps+odometry+detections", ("gps", "odometry"), detections=True, max_start_s=4.0),
]


def _scenario(sensor_set: SensorSet):
    scenario = load_scenario("cluttered-buoys")
    legs = scenario.legs[:3]  # 120 s: the field, a turn, and back along it
    gps = scenario.gps.model_copy(
        update={
            "enabled": "gps" in sensor_set.sensors,
            "grade": "standard",
            "heading_sigma_deg": 0.3 if "heading" in sensor_set.sensors else None,
        }
    )
    return scenario.model_copy(
        update={
            "legs": legs,
            "gps": gps,
            "attitude": scenario.attitude.model_copy(
                update={"enabled": "attitude" in sensor_set.sensors}
            ),
            "odometry": OdometrySim(enabled="odometry" in sensor_set.sensors),
            "detectors": scenario.detectors if sensor_set.detections else {},
        }
    )


def _config(sensor_set: SensorSet):
    names = ("imu", "attitude", "odometry", "gps")
    config = with_sensors(vessel(), **{name: name in sensor_set.sensors for name in names})
    gps = config.gps.model_copy(update={"use_heading": "heading" in sensor_set.sensors})
    update = {"gps": gps}
    if sensor_set.name == "odometry+planar":
        update["detectors"] = radar_config().detectors
        update["vessel"] = radar_config().vessel
    return config.model_copy(update=update)


def _run(sensor_set: SensorSet):
    run = simulate(_scenario(sensor_set))
    estimator = Estimator(_config(sensor_set))
    for measurement in run.measurements:
        if isinstance(measurement, FeatureArray) and sensor_set.name == "odometry+planar":
            measurement = as_radar(measurement)  # the camera's buoys, as a level radar's
        estimator.add(measurement)
    estimator.flush()
    return run, estimator


def _relative_drift(run, estimator) -> float:
    """Horizontal RMS error with the first poses aligned, over the distance travelled."""
    trajectory = estimator.trajectory()
    stamps = np.array([s for s, _ in trajectory])
    positions, rotations = interpolate_poses(np.array(run.truth_times), run.truth_poses, stamps)
    start = gtsam.Pose3(gtsam.Rot3(rotations[0].as_matrix()), positions[0])
    aligned = start.compose(trajectory[0][1].inverse())
    estimated = np.array([aligned.compose(pose).translation() for _, pose in trajectory])
    travelled = np.sum(np.linalg.norm(np.diff(positions, axis=0), axis=1))
    rms = np.sqrt(np.mean(np.sum((estimated[:, :2] - positions[:, :2]) ** 2, axis=1)))
    return float(rms / travelled)


@pytest.mark.parametrize("sensor_set", SETS, ids=lambda s: s.name)
def test_sensor_set_starts_early_and_tracks_the_truth(sensor_set):
    run, estimator = _run(sensor_set)
    status = estimator.status()
    assert status["initialized"] and status["waiting_for"] is None
    assert "poison" not in estimator.ledger.refusals
    needed = [m.stamp for m in run.measurements if _needed(sensor_set, m)]
    assert estimator.keyframe_time(0) - needed[0] <= sensor_set.max_start_s
    if "gps" in sensor_set.sensors:
        result = errors(estimator, run)
        assert result.horizontal_rmse < sensor_set.max_rmse
        assert result.rms_yaw_deg < sensor_set.max_yaw_deg
    else:
        assert _relative_drift(run, estimator) < sensor_set.max_drift
    if sensor_set.detections:
        # Most of the field is seen, and an object is one landmark.
        objects = len(run.scenario.objects)
        static = status["landmarks"].get("static", 0)
        assert 0.8 * objects <= static <= sensor_set.max_landmarks * objects


def _needed(sensor_set: SensorSet, measurement) -> bool:
    """A measurement the set starts from: a fix where there is GPS, else anything it uses."""
    if "gps" in sensor_set.sensors:
        return isinstance(measurement, GpsFix)
    return True
