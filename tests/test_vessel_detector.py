"""Camera vessel/buoy detector: a tiny ONNX model generated here (its outputs are known), the real
onnxruntime session, letterbox, layout detection and NMS; LiDAR depth fusion on synthetic data."""

import numpy as np
import pytest

from frontends.vessels import (
    Box,
    CameraCalibration,
    DepthFusion,
    VesselDetector,
    VesselDetectorConfig,
    decode,
)
from tests.onnx_models import constant_yolo

CLASSES = ["vessel", "buoy"]
# In letterboxed 640x640 pixels: two overlapping vessel boxes (NMS keeps the stronger), a buoy,
# and a weak box under the confidence threshold. (cx, cy, w, h, objectness, p_vessel, p_buoy)
ROWS = np.array(
    [
        [320, 320, 200, 100, 0.9, 0.95, 0.05],
        [325, 322, 190, 104, 0.8, 0.90, 0.10],
        [100, 300, 20, 40, 0.9, 0.10, 0.90],
        [500, 400, 50, 50, 0.2, 0.50, 0.50],
    ],
    dtype=np.float32,
)


def _model(path, layout: str) -> str:
    return constant_yolo(path, ROWS, layout)


@pytest.mark.parametrize("layout", ["v5", "v8"])
def test_generated_model_boxes_decode(tmp_path, layout):
    detector = VesselDetector(_model(tmp_path, layout), VesselDetectorConfig(class_names=CLASSES))
    image = np.full((720, 1280, 3), 80, dtype=np.uint8)  # letterbox: scale 0.5, pad 140 rows
    boxes = sorted(detector.detect(image), key=lambda b: b.object_class)
    assert [b.object_class for b in boxes] == ["buoy", "vessel"]
    buoy, vessel = boxes
    assert vessel.confidence == pytest.approx(0.9 * 0.95, abs=1e-4)
    assert (vessel.x1, vessel.y1, vessel.x2, vessel.y2) == pytest.approx(
        ((320 - 100) / 0.5, (320 - 50 - 140) / 0.5, (320 + 100) / 0.5, (320 + 50 - 140) / 0.5)
    )
    assert (buoy.x1, buoy.y1) == pytest.approx(((100 - 10) / 0.5, (300 - 20 - 140) / 0.5))


def test_unknown_layout_is_an_error():
    with pytest.raises(ValueError, match="fits no layout"):
        decode(np.zeros((1, 9, 9)), classes=2)


def _scene(rng, target_lidar, background_range=90.0):
    """A boat-sized blob of LiDAR points at `target_lidar` in front of a far quay wall."""
    boat = target_lidar + rng.normal(0, [0.6, 1.2, 0.4], (300, 3))
    wall_y, wall_z = np.meshgrid(np.linspace(-30, 30, 120), np.linspace(-1, 4, 20))
    wall = np.column_stack([np.full(wall_y.size, background_range), wall_y.ravel(), wall_z.ravel()])
    return np.vstack([boat, wall])


def _box_around(calibration, points_camera, label="vessel"):
    pixels = points_camera[:, :2] / points_camera[:, 2:3]
    u = pixels[:, 0] * calibration.fx + calibration.cx
    v = pixels[:, 1] * calibration.fy + calibration.cy
    return Box(label, 0.9, u.min(), v.min(), u.max(), v.max())


def test_fused_position_within_2_sigma_and_offset_compensated():
    rng = np.random.default_rng(4)
    calibration = CameraCalibration()
    fusion = DepthFusion(calibration, VesselDetectorConfig())
    extrinsics = calibration.extrinsics()
    speed = 3.0  # m/s forward: 0.6 m in the 200 ms between cloud and image
    target_at_image = np.array([30.0, 2.0, 0.5])  # boat centre, LiDAR frame at image time
    cloud_stamp, image_stamp = 100.0, 100.2
    # The cloud was taken 0.2 s before the image: the boat was then 0.6 m further ahead.
    target_at_cloud = target_at_image + np.array([speed * 0.2, 0, 0])
    cloud = _scene(rng, target_at_cloud)
    boat_now = target_at_image + rng.normal(0, [0.6, 1.2, 0.4], (300, 3))
    box = _box_around(calibration, boat_now @ extrinsics[:3, :3].T + extrinsics[:3, 3])

    def ego_motion(t_from, t_to):
        motion = np.eye(4)
        motion[0, 3] = -speed * (t_to - t_from)  # the vessel moved forward: points move back
        return motion

    truth = extrinsics[:3, :3] @ target_at_image + extrinsics[:3, 3]
    features = fusion.fuse([box], cloud, image_stamp, cloud_stamp, ego_motion)
    assert len(features) == 1
    error = features[0].position - truth
    sigma = np.sqrt(np.diag(features[0].covariance))
    assert np.all(np.abs(error) < 2 * sigma), (error, sigma)
    # Without compensation the depth is off by the 0.6 m the vessel travelled.
    uncompensated = fusion.fuse([box], cloud, image_stamp, cloud_stamp, None)[0]
    assert abs(uncompensated.position[2] - truth[2]) > abs(error[2]) + 0.4


def test_background_behind_the_box_is_separated():
    rng = np.random.default_rng(5)
    calibration = CameraCalibration()
    fusion = DepthFusion(calibration, VesselDetectorConfig())
    extrinsics = calibration.extrinsics()
    target = np.array([25.0, -1.0, 0.8])
    cloud = _scene(rng, target)
    boat = cloud[:300] @ extrinsics[:3, :3].T + extrinsics[:3, 3]
    box = _box_around(calibration, boat)
    feature = fusion.fuse([box], cloud, 1.0, 1.0)[0]
    truth = extrinsics[:3, :3] @ target + extrinsics[:3, 3]
    assert abs(feature.position[2] - truth[2]) < 1.0  # not pulled towards the 90 m wall
