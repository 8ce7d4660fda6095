"""LiDAR dock detector on synthetic scans (open3d ray casting of the harbor)."""

import numpy as np

from frontends.docks import DockDetector, DockDetectorConfig
from frontends.sim.lidar import OS1_128, VLP16, HarborScanner
from frontends.sim.scenario import WorldObject

PIER = WorldObject(
    id="pier",
    object_class="dock_straight",
    position=(20.0, 12.0, 0.5),
    length=24.0,
    width=3.0,
    height=1.2,
)


def _scan(objects, model, sigma, seed=1, position=(20.0, 0.0, 1.0)):
    scanner = HarborScanner(objects, model)
    return scanner.scan(np.eye(3), np.array(position), sigma, np.random.default_rng(seed))


def test_straight_pier_is_found_where_it_is():
    for model in (VLP16, OS1_128):
        points, labels = _scan([PIER], model, 0.0)
        assert np.count_nonzero(labels == 0) > 50  # the pier was hit
        features = DockDetector().detect(points)
        assert len(features) == 1
        feature = features[0]
        assert feature.object_class == "dock_straight"
        # Seen broadside from 12 m: the visible face is 1.5 m in front of the centre line.
        error = feature.position[:2] + np.array([20.0, 0.0]) - np.array(PIER.position[:2])
        assert np.linalg.norm(error) < 2.0
        assert np.all(np.abs(error) < 3 * np.sqrt(np.diag(feature.covariance)[:2]))


def test_wavy_noisy_water_alone_gives_no_dock():
    for sigma in (0.0, 0.1, 0.2):
        points, labels = _scan([], OS1_128, sigma, seed=2)
        assert len(points) > 10000 and np.all(labels == -1)
        detector = DockDetector(DockDetectorConfig(noise_sigma=max(sigma, 0.05)))
        assert detector.detect(points) == []


def test_levelling_with_the_imu_attitude():
    """A rolled sensor sees the water tilted; levelled with its roll the pier is still found."""
    roll = np.radians(8.0)
    rotation = np.array(
        [[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]]
    )
    scanner = HarborScanner([PIER], OS1_128)
    points, _ = scanner.scan(rotation, np.array([20.0, 0.0, 1.0]), 0.0, np.random.default_rng(3))
    features = DockDetector().detect(points, roll=roll)
    assert [f.object_class for f in features] == ["dock_straight"]
