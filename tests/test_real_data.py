"""Real data: the KITTI car log shipped inside the gtsam wheel (IMU 100 Hz, GPS 1 Hz)."""

import pytest

from slam.estimator import Estimator
from slam.validation import GPS_OUTLIER, GPS_RESET
from tests.real_data import Kitti, plain_isam2, positions_at, rmse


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
    plain_smoothed, plain_online = plain_isam2(kitti, config)
    local = kitti.gps[:, 1:4]
    assert smoothed <= 1.1 * rmse(plain_smoothed[inside], local[inside])  # 0.70 vs 0.78 m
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
