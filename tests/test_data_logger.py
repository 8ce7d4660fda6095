"""Data logger: raw data per observation, readable back, within its disk budget."""

import cv2
import numpy as np
import open3d as o3d

from frontends.logger import DataLogger


def test_observations_are_saved_and_rotated(tmp_path):
    rng = np.random.default_rng(0)
    logger = DataLogger(tmp_path / "log", budget_bytes=400_000)
    folders = []
    for i in range(12):
        image = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
        cloud = rng.normal(size=(2000, 3))
        folders.append(
            logger.log(
                "camera_objects",
                1000.0 + i,
                [{"class": "vessel"}],
                image,
                cloud,
                {"latitude_deg": 41.18, "imu_gyro": [0.0, 0.0, 0.01]},
            )
        )
    last = folders[-1]
    assert np.array_equal(cv2.imread(str(last / "image.png")), image)
    read = np.asarray(o3d.io.read_point_cloud(str(last / "cloud.pcd")).points)
    assert np.allclose(read, cloud, atol=1e-5)
    assert "latitude_deg 41.18" in (last / "navigation.txt").read_text()
    assert logger.size() <= 400_000
    assert not folders[0].exists() and last.exists()  # the oldest went first
