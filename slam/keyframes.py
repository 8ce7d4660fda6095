"""When to make a keyframe (thesis 3.3.1): minimum time and distance, forced past a maximum
distance or interval; while a sensor paces the keyframes (GPS fixes flowing), only on its
measurements or when forced."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from slam.config import EstimatorConfig, KeyframePolicy
from slam.graph import VIRTUAL_BIAS_CHARACTER
from slam.placement import PoseEstimate
from slam.sensors.base import Interval

VIRTUAL_IMU_STEP = 0.1  # s, integration step of the constant-velocity model
_VIRTUAL_BIAS_NOISE = gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)


def VIRTUAL_BIAS(index: int) -> int:  # noqa: N802 (a key, as gtsam.symbol_shorthand's are)
    """The key of the virtual IMU's bias on the interval from keyframe `index`."""
    return gtsam.symbol(VIRTUAL_BIAS_CHARACTER, index)


@dataclass
class KeyframeTiming:
    """One keyframe's iSAM2 update: how long it took and how many factors it added."""

    keyframe: int
    stamp: float
    update_seconds: float
    factors: int


class KeyframeSchedule:
    def __init__(self, policy: KeyframePolicy) -> None:
        self.policy = policy

    def due(
        self, elapsed: float, paced_elsewhere: bool, speed: float, travelled: Callable[[], float]
    ) -> bool:
        """Whether a keyframe is due `elapsed` s after the last one, at `speed` m/s;
        `travelled()` (m since the last keyframe) costs a prediction, so it is asked last.
        `paced_elsewhere`: another sensor's measurements time the keyframes now."""
        policy = self.policy
        if elapsed < 1e-3:
            return False
        if paced_elsewhere:
            # The freshest paced measurement then needs no time shift; a forced keyframe is
            # checked only once it is within reach.
            if elapsed >= policy.max_interval + 0.5:
                return True
            reach = elapsed * (speed + 1.0)
            return reach >= policy.max_distance and travelled() >= policy.max_distance
        if elapsed >= policy.max_interval:
            return True
        distance = travelled()
        return distance >= policy.max_distance or (
            elapsed >= policy.min_interval and distance >= policy.min_distance
        )


def constant_velocity(
    config: EstimatorConfig, latest: PoseEstimate, interval: Interval, with_bias: bool
) -> None:
    """Nothing measured the motion: the vessel keeps its velocity, up to white accelerations
    (`fallback_acceleration_sigma`) and rotation rates (`fallback_rotation_sigma`). Written as
    GTSAM's IMU factor on a still, level virtual IMU, so that position, velocity and rotation
    are one kinematic model (X(j) = X(k) + V(k) dt, V(j) = V(k)) with its exact covariance:
    fixes then inform the velocity, and a wrong yaw cannot turn the predicted motion. Without
    IMU bias variables (`with_bias` False) the virtual IMU's zero bias is a leaf variable of its
    own, held at zero: a bias chain would only make every keyframe larger."""
    dt = interval.end_stamp - interval.start_stamp
    gravity = 9.81
    params = gtsam.PreintegrationParams.MakeSharedU(gravity)
    params.setAccelerometerCovariance(np.eye(3) * config.fallback_acceleration_sigma**2)
    params.setGyroscopeCovariance(np.eye(3) * config.fallback_rotation_sigma**2)
    params.setIntegrationCovariance(np.eye(3) * 1e-8)
    motion = gtsam.PreintegratedImuMeasurements(params, gtsam.imuBias.ConstantBias())
    # Specific force of a vessel at constant velocity: gravity's reaction, in its own axes.
    force = latest.pose.rotation().unrotate(np.array([0.0, 0.0, gravity]))
    steps = max(1, int(np.ceil(dt / VIRTUAL_IMU_STEP)))
    for _ in range(steps):
        motion.integrateMeasurement(force, np.zeros(3), dt / steps)
    k, j = interval.start, interval.end
    bias = B(k) if with_bias else VIRTUAL_BIAS(k)
    if not with_bias:
        zero = gtsam.imuBias.ConstantBias()
        interval.values.insert(bias, zero)
        interval.factors.add(gtsam.PriorFactorConstantBias(bias, zero, _VIRTUAL_BIAS_NOISE))
    interval.factors.add(gtsam.ImuFactor(X(k), V(k), X(j), V(j), bias, motion))
