"""LiDAR dock detector on synthetic scans (open3d ray casting of the harbor)."""

import numpy as np
import pytest

from frontends.dock_model import SHIPPED_MODEL
from frontends.docks import DockDetector, DockDetectorConfig
from frontends.sim.lidar import OS1_128, VLP16, HarborScanner, Solid
from frontends.sim.scenario import WorldObject
from slam.config import DOCK_CLASSES

GEOMETRIC = DockDetector()  # the default
LEARNED = DockDetector(DockDetectorConfig(model=str(SHIPPED_MODEL)))

PIER = WorldObject(
    id="pier",
    object_class="dock_straight",
    position=(20.0, 12.0, 0.5),
    length=24.0,
    width=3.0,
    height=1.2,
)


def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(seed)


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


def test_a_ship_stern_is_not_a_dock():
    """The thesis's false dock: the stern of a large ship lying away from the sensor (a 90 x 20
    m hull 6 m high, a deckhouse aft). The shipped model publishes no dock on it."""
    stern = Solid(
        (
            (np.array([0.0, 0.0, 2.75]), np.array([90.0, 20.0, 6.5])),
            (np.array([-30.0, 0.0, 10.0]), np.array([15.0, 16.0, 8.0])),
        ),
        np.array([75.0, 5.0, 0.0]),
        0.1,
    )
    scanner = HarborScanner([], OS1_128, others=(stern,))
    for k, sigma in enumerate((0.0, 0.2, 0.5)):
        points, labels = scanner.scan(np.eye(3), np.array([0.0, 0.0, 1.5]), sigma, _rng(k))
        assert np.count_nonzero(labels == 0) > 1000
        config = DockDetectorConfig(noise_sigma=max(sigma, 0.05))
        assert DockDetector(config).detect(points) != []
        learned = DockDetector(config.model_copy(update={"model": str(SHIPPED_MODEL)}))
        assert learned.detect(points) == []


def test_wavy_noisy_water_alone_gives_no_dock():
    for sigma in (0.0, 0.1, 0.2):
        points, labels = _scan([], OS1_128, sigma, seed=2)
        assert len(points) > 10000 and np.all(labels == -1)
        config = DockDetectorConfig(noise_sigma=max(sigma, 0.05))
        for model in (None, str(SHIPPED_MODEL)):
            detector = DockDetector(config.model_copy(update={"model": model}))
            assert detector.detect(points) == []


def test_levelling_with_the_imu_attitude():
    """A rolled sensor sees the water tilted; levelled with its roll the pier is still found,
    by the rules where it is, by the shipped model as a dock."""
    roll = np.radians(8.0)
    rotation = np.array(
        [[1, 0, 0], [0, np.cos(roll), -np.sin(roll)], [0, np.sin(roll), np.cos(roll)]]
    )
    scanner = HarborScanner([PIER], OS1_128)
    points, _ = scanner.scan(rotation, np.array([20.0, 0.0, 1.0]), 0.0, np.random.default_rng(3))
    (feature,) = DockDetector().detect(points, roll=roll)
    assert feature.object_class == "dock_straight"
    world = np.array([20.0, 0.0, 1.0]) + rotation @ feature.position
    assert np.linalg.norm(world[:2] - np.array(PIER.position[:2])) < 2.0
    assert [f.object_class in DOCK_CLASSES for f in LEARNED.detect(points, roll=roll)] == [True]


def _partial_views(detector: DockDetector) -> tuple[float, float, float, bool]:
    """Each dock type seen from 12 bearings at 20 and 35 m: the share of views with one
    detection, with the right type, the median centre error (m), and whether a straight pier
    was ever called T or U."""
    shapes = {"dock_t": (12.0, 8.0), "dock_u": (14.0, 10.0), "dock_straight": (20.0, 3.0)}
    single = right = views = 0
    errors, straight_wrong = [], False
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
                points, _ = scanner.scan(np.eye(3), position, 0.0, _rng(k))
                found = detector.detect(points)
                views += 1
                single += len(found) == 1
                right += len(found) == 1 and found[0].object_class == object_class
                if len(found) == 1:
                    errors.append(np.linalg.norm(found[0].position[:2] + position[:2]))
                if object_class == "dock_straight":
                    straight_wrong |= any(f.object_class in ("dock_t", "dock_u") for f in found)
    return single / views, right / views, float(np.median(errors)), straight_wrong


@pytest.mark.slow  # 10 s: ray-cast scans of each dock from all around, two detectors
def test_partial_views_of_each_dock_type():
    """Mostly only the faces turned to the sensor are seen: one detection per dock (the pieces
    occlusion splits apart are joined). The geometric rules read the type from how the visible
    faces meet (side views of a T or U can look like a straight pier, so their bar is low) and
    put the dock on the visible box; the shipped model types as well and puts the dock on its
    footprint's centre."""
    single, right, error, straight_wrong = _partial_views(GEOMETRIC)
    assert single >= 0.8 and right >= 0.45 and not straight_wrong
    learned_single, learned_right, learned_error, _ = _partial_views(LEARNED)
    assert learned_single >= 0.8 and learned_right >= right
    # On the footprint's centre: 0.51 m median where the visible box is 1.59 m off.
    assert learned_error < 0.6 and learned_error < error / 2


def test_a_dock_model_from_config_places_and_classifies(tmp_path):
    """A model given in config decides the class and where the footprint's centre is: a model
    that always answers `dock_u`, 2 m past the visible box along its minor axis, away from the
    sensor, puts the pier's detection there; one that answers `none`
    leaves nothing; models that read another descriptor or grid are refused at load."""
    from frontends.dock_model import SCALARS, descriptor_width
    from slam.errors import ConfigError
    from tests.onnx_models import linear_dock_model

    classes = ["dock_u", "none"]
    width = descriptor_width(32)
    footprint = np.array([0.0, 2.0, np.log(14.0), np.log(10.0), 1.0, 0.0])
    points, _ = _scan([PIER], OS1_128, 0.0)
    geometric = DockDetector(DockDetectorConfig(model=None)).detect(points)[0]
    for answer in classes:
        weights = np.zeros((width, 2), dtype=np.float32)
        weights[width - len(SCALARS) + SCALARS.index("length"), classes.index(answer)] = 1.0
        model = linear_dock_model(tmp_path, weights, footprint, classes, np.diag([4.0, 1.0]))
        found = DockDetector(DockDetectorConfig(model=model)).detect(points)
        if answer == "none":
            assert found == []
            continue
        (feature,) = found
        assert feature.object_class == "dock_u" and feature.confidence > 0.99
        # Seen from (20, 0) the pier lies along x at y = 12: its minor axis is y, and away from
        # the sensor is +y; the visible box centre is where the rules put it.
        expected = geometric.position[:2] + np.array([0.0, 2.0])
        assert np.allclose(feature.position[:2], expected, atol=0.3)
        assert np.allclose(np.diag(feature.covariance)[:2], [4.0, 1.0], atol=0.05)
        assert np.allclose(feature.extent[:2], [14.0, 10.0])
    wrong = np.zeros((width - 1, 2), np.float32)
    for weights, meta, reason in (
        (wrong, None, "features"),
        (np.zeros((width, 2), np.float32), {"descriptor": "other/1"}, "describes"),
    ):
        model = linear_dock_model(tmp_path, weights, footprint, classes, np.eye(2), meta)
        with pytest.raises(ConfigError, match=reason):
            DockDetector(DockDetectorConfig(model=model))


@pytest.mark.slow  # 30 s: 40 held-out scenes through two detectors
def test_the_shipped_model_beats_the_rules_on_held_out_scenes():
    """Scenes of the training generator with seeds it never trained on (docks, vessels, walls,
    buoys, debris, ship sterns; noise up to 1 m): the model's detections are far more often
    docks, typed better and nearer their centres, and it rejects what is not a dock; it finds
    fewer of the docks (here 51% against 69%: far, noisy docks it calls none)."""
    from frontends.train.docks_data import TEST_SEED
    from frontends.train.docks_eval import evaluate, merged, summary

    seeds = range(TEST_SEED + 900, TEST_SEED + 940)
    scores = {}
    for name, model in (("learned", str(SHIPPED_MODEL)), ("geometric", None)):
        totals = evaluate(
            lambda sigma, model=model: DockDetector(
                DockDetectorConfig(noise_sigma=max(sigma, 0.05), model=model)
            ),
            seeds,
        )
        scores[name] = summary(merged(list(totals.values())))
    learned, geometric = scores["learned"], scores["geometric"]
    assert learned["docks"] >= 30  # enough docks in view to tell
    assert learned["precision"] >= geometric["precision"] + 0.3
    assert learned["recall"] >= 0.4
    assert learned["class_accuracy"] >= geometric["class_accuracy"] + 0.15
    assert learned["centre_median"] < geometric["centre_median"] / 2
    assert learned["rejected"] >= 0.9 > geometric["rejected"]
    assert learned["sterns"][0] == learned["sterns"][1] > geometric["sterns"][0]
