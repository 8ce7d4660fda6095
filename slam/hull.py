"""The hull's own kinematics, as factors: what a boat does whatever its sensors say. No I/O.

- Sideslip: a hull moves along its bow, so its velocity in base_link has little sway (y) or
  heave (z): land vehicles' non-holonomic constraint, loosened for a boat (currents, waves).
- Level: without an IMU or AHRS to measure them, roll, pitch and height are held near level and
  the waterline (boats are planar to first order), so that nothing else can tilt the vessel.
- Planar detections (a marine radar, a 2-D LiDAR target list) measure a target in the local
  level plane: their factor involves only the vessel's x, y and yaw and the target's x, y.
"""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import V, X

from slam.config import VesselConfig
from slam.frames import skew
from slam.sensors.base import Keyframe, rotation_prior

UNOBSERVED = 1e4  # m^2, rad^2: the directions a level prior leaves free


def sideslip_factor(sigma: float, index: int) -> gtsam.CustomFactor:
    """Sway and heave of the hull near zero: e = [R^T v]_yz (Huber, `sigma` m/s).
    Jacobians: d e / d rotation = [R^T v]x (rows y, z), d e / d v = R^T (rows y, z)."""
    huber = gtsam.noiseModel.mEstimator.Huber.Create(1.345)
    noise = gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Isotropic.Sigma(2, sigma))

    def error(factor, values, jacobians):
        rotation = values.atPose3(factor.keys()[0]).rotation().matrix()
        body = rotation.T @ values.atVector(factor.keys()[1])
        if jacobians is not None:
            jacobians[0] = np.hstack([skew(body)[1:], np.zeros((2, 3))])
            jacobians[1] = rotation.T[1:]
        return body[1:]

    return gtsam.CustomFactor(noise, [X(index), V(index)], error)


def level_factors(vessel: VesselConfig, keyframe: Keyframe) -> None:
    """Roll and pitch near 0 (`level_sigma`) and height near the waterline (`height_sigma`) at
    the keyframe, yaw and x, y left free (its predicted pose gives the yaw the prior is at)."""
    index, factors = keyframe.index, keyframe.factors
    rotation = keyframe.predicted.pose().rotation()
    level = gtsam.Rot3.Ypr(rotation.yaw(), 0.0, 0.0)
    vertical = rotation.unrotate(np.array([0.0, 0.0, 1.0]))  # in base_link, as the error is
    tilt = vessel.level_sigma**2
    covariance = tilt * np.eye(3) + (UNOBSERVED - tilt) * np.outer(vertical, vertical)
    keyframe.add_rebuildable(rotation_prior, X(index), level, covariance)
    height = np.diag([UNOBSERVED, UNOBSERVED, vessel.height_sigma**2])
    factors.add(
        gtsam.PoseTranslationPrior3D(
            X(index), np.zeros(3), gtsam.noiseModel.Gaussian.Covariance(height)
        )
    )


def planar_factor(
    pose_key: int, landmark_key: int, measured: np.ndarray, covariance: np.ndarray, kernel
) -> gtsam.CustomFactor:
    """A target at `measured` (m, x forward and y left in the vessel's level frame) with its 2x2
    `covariance`: e = Rz(yaw)^T (l_xy - t_xy) - measured. It involves the vessel's x, y and yaw
    and the target's x, y only, so it cannot tilt the vessel or move anything vertically."""
    noise = gtsam.noiseModel.Robust.Create(kernel, gtsam.noiseModel.Gaussian.Covariance(covariance))

    def error(factor, values, jacobians):
        pose = values.atPose3(factor.keys()[0])
        landmark = values.atPoint3(factor.keys()[1])
        rotation = pose.rotation().matrix()
        yaw = np.arctan2(rotation[1, 0], rotation[0, 0])
        cos, sin = np.cos(yaw), np.sin(yaw)
        heading = np.array([[cos, sin], [-sin, cos]])  # Rz(yaw)^T in the plane
        offset = landmark[:2] - pose.translation()[:2]
        if jacobians is not None:
            # yaw = atan2(R10, R00) under R -> R Exp(dtheta): d(yaw) / d(dtheta), exactly.
            r = rotation
            norm = r[0, 0] ** 2 + r[1, 0] ** 2
            dyaw = (
                np.array(
                    [
                        0.0,
                        r[1, 0] * r[0, 2] - r[0, 0] * r[1, 2],
                        r[0, 0] * r[1, 1] - r[1, 0] * r[0, 1],
                    ]
                )
                / norm
            )
            turn = np.array([[-sin, cos], [-cos, -sin]]) @ offset
            jacobians[0] = np.hstack([np.outer(turn, dyaw), -heading @ rotation[:2, :]])
            jacobians[1] = np.hstack([heading, np.zeros((2, 1))])
        return heading @ offset - measured

    return gtsam.CustomFactor(noise, [pose_key, landmark_key], error)
