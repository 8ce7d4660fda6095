"""The thesis's map builder (3.3.2), re-implemented as the baseline asv-slam is measured against.

Poses come from navigation alone (GPS+IMU, as the thesis's EKF odometry): landmarks never
correct them. Each detection is put in the map with the pose at its capture time (kinder than the
thesis, which used the latest pose); if it falls inside an existing same-class feature's
covariance ellipse it replaces the feature's position by the average of the last two estimates
(unless it moved less than the minimum feature distance), otherwise it starts a new feature.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam.estimator import Estimator
from slam.evaluation import interpolate_poses
from slam.measurements import FeatureArray

ELLIPSE_SIGMAS = 3.0
MIN_FEATURE_DISTANCE = 0.1  # m


@dataclass
class BaselineFeature:
    object_class: str
    position: np.ndarray
    covariance: np.ndarray


def thesis_map(
    navigation: Estimator, measurements: list
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    stamps = np.array([p.stamp for p in navigation.filtered])
    poses = [p.pose for p in navigation.filtered]
    features: list[BaselineFeature] = []
    arrays = sorted((m for m in measurements if isinstance(m, FeatureArray)), key=lambda m: m.stamp)
    for array in arrays:
        if array.stamp < stamps[0]:
            continue
        positions, rotations = interpolate_poses(stamps, poses, np.array([array.stamp]))
        rotation = rotations[0].as_matrix()
        mount = navigation.frames[array.frame_id]
        for feature in array.features:
            body = mount.transformFrom(np.asarray(feature.position))
            world = positions[0] + rotation @ body
            # Thesis eq. 3.2: C' = R C R^T.
            full_rotation = rotation @ mount.rotation().matrix()
            covariance = full_rotation @ np.asarray(feature.covariance) @ full_rotation.T
            _merge(features, feature.object_class, world, covariance)
    return {i: (f.position, f.covariance) for i, f in enumerate(features)}


def _merge(
    features: list[BaselineFeature], object_class: str, position: np.ndarray, covariance: np.ndarray
) -> None:
    for feature in features:
        if feature.object_class != object_class:
            continue
        offset = position - feature.position
        inside = offset[:2] @ np.linalg.solve(feature.covariance[:2, :2], offset[:2])
        if inside <= ELLIPSE_SIGMAS**2:
            if np.linalg.norm(offset) >= MIN_FEATURE_DISTANCE:
                feature.position = 0.5 * (feature.position + position)
                feature.covariance = 0.5 * (feature.covariance + covariance)
            return
    features.append(BaselineFeature(object_class, position, covariance))
