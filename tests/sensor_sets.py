"""The sensor sets of docs/estimator.md, each on the simulator's buoy field, for the tests
(tests/test_sensor_sets.py) and the benchmark (benchmarks/sensor_sets_bench.py).

Sets with GPS are scored in the map frame (their fixes tie it to WGS84); sets without it start
the map at their first pose, so their trajectory is compared with the truth after aligning the
first poses, and held to a fraction of the distance travelled."""

from dataclasses import dataclass

import gtsam
import numpy as np

from frontends.sim.scenario import OdometrySim
from slam.estimator import Estimator
from slam.evaluation import interpolate_poses
from slam.measurements import FeatureArray, GpsFix
from tests.factories import as_radar, radar_config, simulate, vessel, with_sensors
from transport.tools.simulate import load_scenario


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


def scenario_for(sensor_set: SensorSet):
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


def config_for(sensor_set: SensorSet):
    names = ("imu", "attitude", "odometry", "gps")
    config = with_sensors(vessel(), **{name: name in sensor_set.sensors for name in names})
    gps = config.gps.model_copy(update={"use_heading": "heading" in sensor_set.sensors})
    update = {"gps": gps}
    if sensor_set.name == "odometry+planar":
        update["detectors"] = radar_config().detectors
        update["vessel"] = radar_config().vessel
    return config.model_copy(update=update)


def run_set(sensor_set: SensorSet):
    run = simulate(scenario_for(sensor_set))
    estimator = Estimator(config_for(sensor_set))
    for measurement in run.measurements:
        if isinstance(measurement, FeatureArray) and sensor_set.name == "odometry+planar":
            measurement = as_radar(measurement)  # the camera's buoys, as a level radar's
        estimator.add(measurement)
    estimator.flush()
    return run, estimator


def relative_drift(run, estimator) -> float:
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


def needed(sensor_set: SensorSet, measurement) -> bool:
    """A measurement the set starts from: a fix where there is GPS, else anything it uses."""
    if "gps" in sensor_set.sensors:
        return isinstance(measurement, GpsFix)
    return True


def start_delay(sensor_set: SensorSet, run, estimator) -> float:
    """Seconds from the first measurement the set needs to the first keyframe."""
    first = next(m.stamp for m in run.measurements if needed(sensor_set, m))
    return estimator.keyframe_time(0) - first
