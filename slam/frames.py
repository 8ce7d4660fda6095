"""Static frames of the vessel and pose/covariance conventions shared by the core. No I/O."""

from __future__ import annotations

import gtsam
import numpy as np

from slam.config import SlamConfig


def pose_from(position: np.ndarray, quaternion_xyzw: np.ndarray) -> gtsam.Pose3:
    x, y, z, w = quaternion_xyzw
    return gtsam.Pose3(gtsam.Rot3.Quaternion(w, x, y, z), np.asarray(position, dtype=float))


def vessel_frames(config: SlamConfig) -> dict[str, gtsam.Pose3]:
    """Every sensor frame's pose in base_link (the vessel config's static transforms)."""
    frames = {
        name: pose_from(t.translation, t.rotation_xyzw) for name, t in config.vessel.frames.items()
    }
    frames[config.vessel.base_frame] = gtsam.Pose3()
    # A disabled sensor need not have a frame (a radar-only boat has no IMU): it is never used,
    # and its modules may still be built.
    for section in (config.imu, config.attitude, config.gps):
        if not section.enabled:
            frames.setdefault(section.frame_id, gtsam.Pose3())
    return frames


def skew(vector: np.ndarray) -> np.ndarray:
    """[v]x: skew(v) @ u == cross(v, u)."""
    x, y, z = vector
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def skews(vectors: np.ndarray) -> np.ndarray:
    """`skew` of each row of `vectors` (n, 3) -> (n, 3, 3)."""
    x, y, z = np.asarray(vectors, dtype=float).T
    zero = np.zeros_like(x)
    rows = [np.stack(row, axis=-1) for row in ((zero, -z, y), (z, zero, -x), (-y, x, zero))]
    return np.stack(rows, axis=-2)


def pose_part_each(levers: np.ndarray, pose_covariances: np.ndarray) -> np.ndarray:
    """`pose_part` of each pose covariance (n, 6, 6) at each lever (d, 3) -> (d, n, 3, 3)."""
    swings = skews(levers)[:, None]
    rotation = pose_covariances[None, :, 3:, 3:]
    return pose_covariances[None, :, :3, :3] + swings @ rotation @ swings.swapaxes(-1, -2)


def world_covariance(pose: gtsam.Pose3, tangent_covariance: np.ndarray) -> np.ndarray:
    """GTSAM's body-tangent Pose3 covariance (rx ry rz x y z) -> map axes (x y z rx ry rz)."""
    rotation = pose.rotation().matrix()
    jacobian = np.zeros((6, 6))
    jacobian[:3, 3:] = rotation  # translation perturbation R*dv
    jacobian[3:, :3] = rotation  # rotation perturbation R*dw
    return jacobian @ tangent_covariance @ jacobian.T


def pose_part(lever: np.ndarray, pose_covariance: np.ndarray) -> np.ndarray:
    """What a pose's uncertainty (6x6, map axes, position first) adds to a point at `lever`
    (m, map axes) from it: the position's, and the rotation's swung through the lever. A stack
    of pose covariances (n, 6, 6) gives a stack (n, 3, 3)."""
    swing = skew(lever)
    return pose_covariance[..., :3, :3] + swing @ pose_covariance[..., 3:, 3:] @ swing.T
