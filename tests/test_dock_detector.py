"""LiDAR dock detector on synthetic scans (open3d ray casting of the harbor)."""

import numpy as np
import pytest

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


@pytest.mark.slow  # 5 s: ray-cast scans of each dock from all around
def test_partial_views_of_each_dock_type():
    """Each dock type seen from 12 bearings at 20 and 35 m, mostly only the faces turned to the
    sensor: one detection per dock (the pieces occlusion splits apart are joined), and the type
    read from how the visible faces meet. Side views of a T or U can look like a straight pier,
    so the bar for those is lower; a straight pier is never called T or U."""
    shapes = {
        "dock_t": (12.0, 8.0),
        "dock_u": (14.0, 10.0),
        "dock_straight": (20.0, 3.0),
    }
    single = right = views = 0
    for object_class, (length, width) in shapes.items():
        dock = WorldObject(
            id="dock",
            object_class=object_class,
            position=(0.0, 0.0, 0.5),
            yaw_deg=30.0,
            length=length,
            width=width,
        )
        scanner = HarborScanner([dock], OS1_128)
        for k, bearing in enumerate(np.radians(np.arange(0, 360, 30))):
            for distance in (20.0, 35.0):
                position = np.array([distance * np.cos(bearing), distance * np.sin(bearing), 1.0])
                points, _ = scanner.scan(np.eye(3), position, 0.0, np.random.default_rng(k))
                found = DockDetector().detect(points)
                views += 1
                single += len(found) == 1
                right += len(found) == 1 and found[0].object_class == object_class
                if object_class == "dock_straight":
                    assert [f.object_class for f in found] == ["dock_straight"]
    assert single / views >= 0.8
    assert right / views >= 0.45


def test_onnx_classifier_from_config(tmp_path):
    """A learned classifier given in config decides the type from the top view: a model that
    scores cells along the major axis for one class and along the minor axis for another puts
    the long pier in the first, and the swapped model in the second."""
    import pytest

    from slam.errors import ConfigError
    from tests.onnx_models import linear_top_view_classifier

    cells = 32
    classes = ["dock_t", "dock_u", "dock_straight", "unknown"]
    index0, index1 = np.meshgrid(np.arange(cells), np.arange(cells), indexing="ij")
    along_major = (np.abs(index1 - cells / 2) < 2).ravel().astype(np.float32)
    along_minor = (np.abs(index0 - cells / 2) < 2).ravel().astype(np.float32)
    points, _ = _scan([PIER], OS1_128, 0.0)
    for major_class, minor_class in (("dock_straight", "dock_u"), ("unknown", "dock_t")):
        weights = np.zeros((cells * cells, len(classes)), dtype=np.float32)
        weights[:, classes.index(major_class)] = along_major
        weights[:, classes.index(minor_class)] = along_minor
        model = linear_top_view_classifier(tmp_path, weights, cells)
        detector = DockDetector(DockDetectorConfig(classifier_model=model))
        (feature,) = detector.detect(points)
        assert feature.object_class == major_class and feature.confidence > 0.9
    wrong = linear_top_view_classifier(tmp_path, np.zeros((16 * 16, 4), np.float32), 16)
    with pytest.raises(ConfigError, match="expected"):
        DockDetector(DockDetectorConfig(classifier_model=wrong))
