"""Real data: the KITTI car log shipped inside the gtsam wheel (IMU 100 Hz, GPS 1 Hz)."""

import numpy as np
import pytest

from slam.estimator import Estimator
from slam.geodesy import LocalFrame
from slam.validation import GPS_OUTLIER, GPS_RESET
from tests.real_data import (
    DATUM,
    EPOCH,
    GazeboAsv,
    Kitti,
    VictoriaPark,
    plain_isam2,
    positions_at,
    rmse,
)

pytestmark = pytest.mark.slow  # three real logs and their plain-GTSAM baselines, 7 s


@pytest.fixture(scope="module")
def kitti_run():
    kitti = Kitti.load()
    config = kitti.config()
    estimator = Estimator(config)
    for measurement in kitti.measurements():
        estimator.add(measurement)
    estimator.flush()
    return kitti, config, estimator


def test_real_imu_gps_log_as_good_as_plain_gtsam(kitti_run):
    """It diverged: 244 of 469 fixes refused in blocks of about 10 s, real-time error 289 m,
    smoothed 33 m. A second of interpolated IMU data at 39 s is what starts it. Plain GTSAM
    iSAM2 on the same IMU model and fixes, without a gate, is the baseline (same process)."""
    kitti, config, estimator = kitti_run
    stamps, fixes = kitti.fixes_in(estimator.local_frame)
    inside = (stamps >= estimator.keyframe_time(0)) & (stamps <= estimator.keyframe_time(-1))
    smoothed = rmse(positions_at(stamps[inside], estimator.trajectory()), fixes[inside])
    online = rmse(positions_at(stamps[inside], estimator.filtered_trajectory()), fixes[inside])
    plain_smoothed, plain_online = plain_isam2(*kitti.plain_inputs(), config)
    local = kitti.gps[:, 1:4]
    assert smoothed <= 1.1 * rmse(plain_smoothed[inside], local[inside])  # 0.60 vs 0.82 m
    assert online <= rmse(plain_online[inside], local[inside])


def test_no_block_of_refusals_outlasts_the_reset_time(kitti_run):
    _, config, estimator = kitti_run
    refused = sorted(d.stamp for d in estimator.ledger.decisions if d.reason == GPS_OUTLIER)
    resets = [d for d in estimator.ledger.decisions if d.reason == GPS_RESET]
    assert resets and all("reset to the fix" in d.detail for d in resets)
    assert len(refused) < 20  # of 469 (244 before)
    blocks, start = [], None
    for previous, stamp in zip([None, *refused], refused, strict=False):
        if previous is None or stamp - previous > 1.5:
            start = stamp
        blocks.append(stamp - start)
    assert max(blocks) <= config.gps.gate_reset_after + 1.0  # one fix period at 1 Hz
    assert estimator.status()["health"]["gps_rejected_for_s"] == 0.0


@pytest.fixture(scope="module")
def gazebo_run():
    gazebo = GazeboAsv.load()
    estimator = Estimator(gazebo.config())
    for measurement in gazebo.measurements():
        estimator.add(measurement)
    estimator.flush()
    return gazebo, estimator


def test_gazebo_asv_starts_in_the_first_second_with_the_right_yaw(gazebo_run):
    """It started at 5.2 s (waiting for 12 m of course), 40-70% worse than plain GTSAM; started
    at 1 s by a shorter baseline, the yaw ended 52.7 deg wrong. The hull's sideslip factor now
    holds the yaw to the course."""
    gazebo, estimator = gazebo_run
    assert estimator.keyframe_time(0) - gazebo.stamps[0] <= 1.0 + 1e-6
    truth = np.array(
        [estimator.local_frame.to_map(*LocalFrame(DATUM).to_wgs84(p)) for p in gazebo.truth]
    )
    fixes = gazebo.noisy_fixes()
    inside = (fixes[:, 0] + EPOCH >= estimator.keyframe_time(0)) & (
        fixes[:, 0] + EPOCH <= estimator.keyframe_time(-1)
    )
    at = np.searchsorted(gazebo.rows[:, 0], fixes[inside, 0])
    ours = rmse(positions_at(EPOCH + fixes[inside, 0], estimator.trajectory()), truth[at])
    imu, gps, sigma = gazebo.plain_inputs()
    course = gps[5, 1:3] - gps[0, 1:3]  # what asv-slam starts on: the first second's course
    start_yaw = float(np.arctan2(course[1], course[0]))
    smoothed, _ = plain_isam2(imu, gps, sigma, estimator.config, 5, start_yaw)
    plain = rmse(smoothed[inside], gazebo.truth[at])
    assert ours <= 1.1 * plain
    final = estimator.trajectory()[-1][1].rotation().yaw()
    error = (final - gazebo.true_yaw(len(gazebo.rows) - 1) + np.pi) % (2 * np.pi) - np.pi
    assert abs(np.degrees(error)) < 5.0


def test_victoria_park_planar_sightings_without_ids_run_level_and_finite():
    """The 2-D range/bearing log with its tree ids removed: it crashed (`LinAlgError: Singular
    matrix` in association) after rolling the car over. Its accuracy against the batch optimum
    is not there yet (benchmarks/results/real_data.md); it runs, level and finite."""
    park = VictoriaPark.load()
    park.odometry = park.odometry[:300]
    kept = set(park.poses())
    park.sightings = {pose: seen for pose, seen in park.sightings.items() if pose in kept}
    estimator = Estimator(park.config())
    for measurement in park.measurements():
        estimator.add(measurement)
    estimator.flush()
    poses = [pose for _, pose in estimator.trajectory()]
    assert len(poses) > 50 and "poison" not in estimator.ledger.refusals
    assert all(np.isfinite(p.matrix()).all() for p in poses)
    assert max(abs(p.rotation().roll()) + abs(p.rotation().pitch()) for p in poses) < 0.05
    assert max(abs(p.translation()[2]) for p in poses) < 0.5
