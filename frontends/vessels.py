"""Camera vessel and buoy detector (thesis 3.2.1): any YOLO exported to ONNX, run with onnxruntime,
letterbox and NMS with OpenCV; depth from the LiDAR points inside each box (K-means on range
separates the object from what is behind it). No I/O: images and clouds in, features out."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
import onnxruntime
from pydantic import Field

from slam.config import StrictModel
from slam.measurements import Feature


class CameraCalibration(StrictModel):
    """Pinhole intrinsics with OpenCV distortion, and the LiDAR -> camera extrinsics."""

    width: int = Field(1440, gt=0)
    height: int = Field(1080, gt=0)
    fx: float = Field(1400.0, gt=0)
    fy: float = Field(1400.0, gt=0)
    cx: float = 720.0
    cy: float = 540.0
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    # 4x4 row-major transform of LiDAR points into the camera optical frame (x right, y down,
    # z forward). Default: the Nautilus frames, camera 0.1 m ahead of and below the LiDAR.
    camera_from_lidar: tuple[float, ...] = (
        0, -1, 0, 0,
        0, 0, -1, -0.1,
        1, 0, 0, -0.1,
        0, 0, 0, 1,
    )  # fmt: skip

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def extrinsics(self) -> np.ndarray:
        return np.array(self.camera_from_lidar, dtype=float).reshape(4, 4)


class VesselDetectorConfig(StrictModel):
    class_names: list[str] = Field(default_factory=lambda: ["vessel", "buoy"])
    input_size: int = Field(640, gt=0)
    confidence_threshold: float = Field(0.35, gt=0, lt=1)
    nms_threshold: float = Field(0.45, gt=0, lt=1)
    min_points: int = Field(5, ge=1)  # LiDAR points needed in a box to give it a depth
    pixel_sigma: float = Field(4.0, gt=0)  # box-centre uncertainty, px


@dataclass(frozen=True)
class Box:
    object_class: str
    confidence: float
    x1: float
    y1: float
    x2: float
    y2: float


def letterbox(image: np.ndarray, size: int) -> tuple[np.ndarray, float, tuple[float, float]]:
    """Resize keeping the aspect ratio and pad to size x size (grey 114, as YOLO does)."""
    height, width = image.shape[:2]
    scale = min(size / width, size / height)
    resized = cv2.resize(
        image, (round(width * scale), round(height * scale)), interpolation=cv2.INTER_LINEAR
    )
    pad_x, pad_y = (size - resized.shape[1]) / 2, (size - resized.shape[0]) / 2
    top, left = round(pad_y - 0.1), round(pad_x - 0.1)
    bottom, right = size - resized.shape[0] - top, size - resized.shape[1] - left
    padded = cv2.copyMakeBorder(
        resized, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(114, 114, 114)
    )
    return padded, scale, (left, top)


def decode(output: np.ndarray, classes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boxes (cx, cy, w, h), scores and class ids from a YOLO output, whatever its layout:
    v5/v7 (1, N, 5 + C) with objectness, or v8 (1, 4 + C, N) without. Told apart by shape."""
    rows = np.squeeze(output, axis=0)
    if rows.shape[-1] == 5 + classes:  # v5 / v7
        scores = rows[:, 5:] * rows[:, 4:5]
    elif rows.shape[0] == 4 + classes:  # v8: attributes first
        rows = rows.T
        scores = rows[:, 4:]
    elif rows.shape[-1] == 4 + classes:  # v8 exported transposed
        scores = rows[:, 4:]
    else:
        raise ValueError(
            f"YOLO output of shape {output.shape} fits no layout for {classes} classes"
        )
    class_ids = np.argmax(scores, axis=1)
    return rows[:, :4], scores[np.arange(len(rows)), class_ids], class_ids


class VesselDetector:
    def __init__(self, model_path: str, config: VesselDetectorConfig | None = None) -> None:
        self.config = config or VesselDetectorConfig()
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = 1
        self.session = onnxruntime.InferenceSession(
            model_path, options, providers=["CPUExecutionProvider"]
        )
        self.input_name = self.session.get_inputs()[0].name

    def detect(self, image_bgr: np.ndarray) -> list[Box]:
        config = self.config
        padded, scale, (left, top) = letterbox(image_bgr, config.input_size)
        blob = cv2.dnn.blobFromImage(padded, 1 / 255.0, swapRB=True)
        output = self.session.run(None, {self.input_name: blob})[0]
        boxes, scores, class_ids = decode(output, len(config.class_names))
        keep = scores >= config.confidence_threshold
        boxes, scores, class_ids = boxes[keep], scores[keep], class_ids[keep]
        corners = np.column_stack(
            [boxes[:, 0] - boxes[:, 2] / 2, boxes[:, 1] - boxes[:, 3] / 2, boxes[:, 2], boxes[:, 3]]
        )
        chosen = cv2.dnn.NMSBoxesBatched(
            corners.tolist(),
            scores.tolist(),
            class_ids.tolist(),
            config.confidence_threshold,
            config.nms_threshold,
        )
        result = []
        for i in np.array(chosen).reshape(-1):
            x, y, w, h = corners[i]
            result.append(
                Box(
                    config.class_names[class_ids[i]],
                    float(scores[i]),
                    (x - left) / scale,
                    (y - top) / scale,
                    (x + w - left) / scale,
                    (y + h - top) / scale,
                )
            )
        return result


class DepthFusion:
    """3-D positions of image boxes from the LiDAR cloud nearest in time."""

    def __init__(self, calibration: CameraCalibration, config: VesselDetectorConfig) -> None:
        self.calibration = calibration
        self.config = config

    def fuse(
        self,
        boxes: list[Box],
        cloud: np.ndarray,
        image_stamp: float,
        cloud_stamp: float,
        ego_motion: Callable[[float, float], np.ndarray] | None = None,
    ) -> list[Feature]:
        """Features in the camera frame, stamped (by the caller) with the image's capture time.

        `ego_motion(t_from, t_to)` gives the 4x4 transform taking LiDAR-frame points captured at
        t_from into the LiDAR frame at t_to: the vessel moved between cloud and image, and an
        uncompensated offset puts the object where it is not (the thesis's false vessel).
        """
        points = np.asarray(cloud, dtype=float)
        extrinsics = self.calibration.extrinsics()
        if ego_motion is not None and cloud_stamp != image_stamp:
            extrinsics = extrinsics @ ego_motion(cloud_stamp, image_stamp)
        # One 3x4 transform for compensation and extrinsics, on float32 for the big cloud.
        camera = points.astype(np.float32) @ extrinsics[:3, :3].T.astype(np.float32)
        camera += extrinsics[:3, 3].astype(np.float32)
        camera = self._in_view(camera, boxes).astype(float)
        if not len(camera):
            return []
        distortion = np.array(self.calibration.distortion)
        if np.any(distortion):
            pixels, _ = cv2.projectPoints(
                camera, np.zeros(3), np.zeros(3), self.calibration.matrix(), distortion
            )
            pixels = pixels.reshape(-1, 2)
        else:  # plain pinhole: the same numbers without OpenCV's per-point overhead
            cal = self.calibration
            pixels = np.column_stack(
                [
                    cal.fx * camera[:, 0] / camera[:, 2] + cal.cx,
                    cal.fy * camera[:, 1] / camera[:, 2] + cal.cy,
                ]
            )
        features = []
        for box in boxes:
            inside = (
                (pixels[:, 0] >= box.x1)
                & (pixels[:, 0] <= box.x2)
                & (pixels[:, 1] >= box.y1)
                & (pixels[:, 1] <= box.y2)
            )
            feature = self._object_in_box(box, camera[inside])
            if feature is not None:
                features.append(feature)
        return features

    def _in_view(self, camera: np.ndarray, boxes: list[Box]) -> np.ndarray:
        """Points in front of the camera whose (undistorted) ray falls near the union of the
        boxes: a cheap cut before projecting a 131k-point cloud."""
        if not boxes:
            return camera[:0]
        cal = self.calibration
        margin = 0.1 * cal.width
        u_low = (min(b.x1 for b in boxes) - margin - cal.cx) / cal.fx
        u_high = (max(b.x2 for b in boxes) + margin - cal.cx) / cal.fx
        v_low = (min(b.y1 for b in boxes) - margin - cal.cy) / cal.fy
        v_high = (max(b.y2 for b in boxes) + margin - cal.cy) / cal.fy
        z = camera[:, 2]
        ahead = z > 0.5
        x, y = camera[:, 0], camera[:, 1]
        keep = ahead & (x > u_low * z) & (x < u_high * z) & (y > v_low * z) & (y < v_high * z)
        return camera[keep]

    def _object_in_box(self, box: Box, points: np.ndarray) -> Feature | None:
        if len(points) < self.config.min_points:
            return None
        ranges = np.linalg.norm(points, axis=1).astype(np.float32)
        if len(points) >= 2 * self.config.min_points and np.ptp(ranges) > 1.0:
            criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.01)
            _, labels, centers = cv2.kmeans(
                ranges.reshape(-1, 1), 2, None, criteria, 3, cv2.KMEANS_PP_CENTERS
            )
            near = int(np.argmin(centers.ravel()))
            # The object is the near cluster (the background lies behind it).
            chosen = labels.ravel() == near
            if np.count_nonzero(chosen) >= self.config.min_points:
                points = points[chosen]
        centroid = points.mean(axis=0)
        spread = np.cov(points.T) if len(points) > 3 else np.eye(3) * 0.25
        depth = centroid[2]
        lateral = self.config.pixel_sigma * depth / self.calibration.fx
        covariance = spread / len(points) + np.diag([lateral**2, lateral**2, 0.0])
        # The visible surface is the object's near side: its centre lies up to half a width behind.
        width = (box.x2 - box.x1) * depth / self.calibration.fx
        covariance[2, 2] += (0.25 * width) ** 2 + 0.05**2
        extent = np.array(
            [width, np.ptp(points[:, 2]), (box.y2 - box.y1) * depth / self.calibration.fy]
        )
        return Feature(
            box.object_class,
            centroid,
            0.5 * (covariance + covariance.T),
            box.confidence,
            extent=extent,
        )
