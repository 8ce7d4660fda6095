"""Small synthetic scenarios and runs for tests (kept short so the suite stays quick)."""

from __future__ import annotations

import dataclasses
from functools import cache
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from frontends.sim.scenario import Leg, Outage, Scenario, WorldObject
from frontends.sim.simulator import SimulatedRun, Simulator
from slam.config import DetectorConfig, FrameTransform, SlamConfig
from slam.estimator import Estimator
from slam.evaluation import TrajectoryErrors, trajectory_errors
from slam.geodesy import Datum, LocalFrame
from slam.measurements import FeatureArray
from transport.service.configfile import dump_toml, load_vessel

LEGS = [
    Leg(duration=25, speed=2.0),
    Leg(duration=20, speed=2.0, yaw_rate_deg=8.0),
    Leg(duration=30, speed=2.5),
    Leg(duration=20, speed=1.5, yaw_rate_deg=-9.0),
    Leg(duration=25, speed=2.0),
]


def scenario(name: str = "test", **overrides) -> Scenario:
    # No detectors unless a test asks: these runs are about navigation, not landmarks.
    data = {"name": name, "seed": 7, "initial_heading_deg": 20.0, "legs": LEGS, "detectors": {}}
    data.update(overrides)
    return Scenario.model_validate(data)


@cache
def vessel(name: str = "nautilus") -> SlamConfig:
    return load_vessel(name)


def lagged_vessel_file(folder: Path, lag: float) -> tuple[SlamConfig, Path]:
    """The vessel with a reorder lag of `lag` s, and its TOML in `folder` for a daemon: for a
    test that paces its inputs from more than one process, where a busy core delays one."""
    config = with_estimator(vessel(), lag=lag)
    path = folder / f"lag{lag:g}.toml"
    path.write_text(dump_toml(config))
    return config, path


def with_estimator(config: SlamConfig, **fields) -> SlamConfig:
    """`config` with the named `estimator` fields replaced (window, lag, ...)."""
    return config.model_copy(update={"estimator": config.estimator.model_copy(update=fields)})


def with_sensors(config: SlamConfig, **enabled: bool) -> SlamConfig:
    """`config` with the named sensor sections (imu, attitude, gps, odometry) on or off."""
    update = {
        name: getattr(config, name).model_copy(update={"enabled": on})
        for name, on in enabled.items()
    }
    return config.model_copy(update=update)


def gps_lost_at(scn: Scenario, start: float) -> Scenario:
    """`scn` with GPS lost from `start` (s) to the end."""
    outage = Outage(start=start, duration=scn.duration)
    return scn.model_copy(update={"gps": scn.gps.model_copy(update={"outages": [outage]})})


def with_leaving_vessel(scn: Scenario) -> Scenario:
    """`scn` (thesis-manual-L's harbor) with a vessel moored near the route that leaves at 40 s."""
    leaving = WorldObject(
        id="leaver",
        object_class="vessel",
        position=(92.0, 18.0, 0.5),
        length=8.0,
        width=3.0,
        velocity=(0.0, 1.2, 0.0),
        moving_from=40.0,
    )
    return scn.model_copy(update={"objects": [*scn.objects, leaving]})


def simulate(scn: Scenario, config: SlamConfig | None = None) -> SimulatedRun:
    return Simulator(scn, config or vessel(scn.vessel)).run()


def estimate(run: SimulatedRun, config: SlamConfig | None = None) -> Estimator:
    estimator = Estimator(config or vessel(run.scenario.vessel))
    for measurement in run.measurements:
        estimator.add(measurement)
    estimator.flush()
    return estimator


def truth_frame(run: SimulatedRun) -> LocalFrame:
    return LocalFrame(Datum(*run.scenario.datum))


def errors(estimator: Estimator, run: SimulatedRun, smoothed: bool = True) -> TrajectoryErrors:
    trajectory = estimator.trajectory() if smoothed else estimator.filtered_trajectory()
    return trajectory_errors(
        trajectory, run.truth_times, run.truth_poses, estimator.local_frame, truth_frame(run)
    )


RADAR_HEIGHT = 2.0  # m above base_link


def radar_config() -> SlamConfig:
    """Odometry and a level radar at the mast (2 m up), no IMU, AHRS or GPS."""
    config = with_sensors(vessel(), imu=False, attitude=False, gps=False)
    frames = {**config.vessel.frames, "radar": FrameTransform(translation=(0.0, 0.0, RADAR_HEIGHT))}
    return config.model_copy(
        update={
            "vessel": config.vessel.model_copy(update={"frames": frames}),
            "detectors": {
                "radar": DetectorConfig(frame_id="radar", planar=True, noise_floor_sigma=0.3)
            },
        }
    )


def as_radar(array: FeatureArray) -> FeatureArray:
    """The camera's detections as a level radar at the mast would report them: x, y in its own
    (base_link-aligned) frame, no height."""
    mount = vessel().vessel.frames[array.frame_id]
    rotation = Rotation.from_quat(mount.rotation_xyzw).as_matrix()
    features = []
    for feature in array.features:
        body = rotation @ np.asarray(feature.position) + np.asarray(mount.translation)
        covariance = rotation @ np.asarray(feature.covariance) @ rotation.T
        covariance[2, :], covariance[:, 2] = 0.0, 0.0
        covariance[2, 2] = 1.0
        position = np.array([body[0], body[1], 0.0])
        features.append(dataclasses.replace(feature, position=position, covariance=covariance))
    return FeatureArray(array.stamp, "radar", "radar", tuple(features), planar=True)


def simulate_recording(scn: Scenario, folder) -> tuple:
    """`scn` simulated and recorded in `folder`, as `slam simulate` does: the recording and
    its message count."""
    from transport.tools.simulate import simulate as simulate_recorded
    from transport.wire.recording import RECORDING_NAME, read_messages

    simulate_recorded(scn, vessel(), folder)
    path = folder / RECORDING_NAME
    return path, sum(1 for _ in read_messages(path))


def harbor_with_landmarks(folder) -> tuple:
    """The first three legs past a buoy and a pier that the simulated camera and LiDAR detect,
    recorded in `folder`."""
    objects = [
        WorldObject(id="buoy", object_class="buoy", position=(55.7, 22.4, 0.3)),
        WorldObject(
            id="pier", object_class="dock_straight", position=(32.5, 27.8, 0.5), length=24.0
        ),
    ]
    detectors = Scenario.model_fields["detectors"].default_factory()
    return simulate_recording(scenario(legs=LEGS[:3], objects=objects, detectors=detectors), folder)
