"""Real data: the KITTI car log shipped inside the gtsam wheel (IMU 100 Hz, GPS 1 Hz)."""

import numpy as np
import pytest

from slam.estimator import Estimator
from slam.validation import GPS_OUTLIER, GPS_RESET
from tests.real_data import Kitti


@pytest.fixture(scope="module")
def kitti_run():
    kitti = Kitti.load()
    config = kitti.config()
    estimator = Estimator(config)
    for measurement in kitti.measurements():
        estimator.add(measurement)
    estimator.flush()
    return kitti, config, estimator


def test_real_imu_gps_log_fits_its_fixes(kitti_run):
    """It diverged: 244 of 469 fixes refused in blocks of about 10 s, real-time error 289 m,
    smoothed 33 m (plain GTSAM iSAM2 on the same factors, without a gate: 0.645 m, as the
    real-data issue measured it). A second of interpolated IMU data at 39 s is what starts it."""
    kitti, _, estimator = kitti_run
    stamps, fixes = kitti.fixes_in(estimator.local_frame)
    trajectory = estimator.trajectory()
    keyframes = np.array([s for s, _ in trajectory])
    positions = np.array([p.translation() for _, p in trajectory])
    inside = (stamps >= keyframes[0]) & (stamps <= keyframes[-1])
    at_fixes = np.column_stack(
        [np.interp(stamps[inside], keyframes, positions[:, axis]) for axis in range(3)]
    )
    rmse = float(np.sqrt(np.mean(np.sum((at_fixes - fixes[inside]) ** 2, axis=1))))
    assert rmse < 0.75  # 0.70 m measured
    filtered = estimator.filtered_trajectory()
    online = np.array([p.translation() for _, p in filtered])
    online_at = np.column_stack(
        [np.interp(stamps[inside], [s for s, _ in filtered], online[:, a]) for a in range(3)]
    )
    assert float(np.sqrt(np.mean(np.sum((online_at - fixes[inside]) ** 2, axis=1)))) < 1.5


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
