"""When to make a keyframe (thesis 3.3.1): minimum time and distance, forced past a maximum
distance or interval; while a sensor paces the keyframes (GPS fixes flowing), only on its
measurements or when forced."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from slam.config import EstimatorConfig, KeyframePolicy
from slam.placement import PoseEstimate
from slam.sensors.base import Interval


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


def constant_velocity(config: EstimatorConfig, latest: PoseEstimate, interval: Interval) -> None:
    """Nothing measured the motion: a weak constant-velocity prior keeps X(j) determined."""
    dt = interval.end_stamp - interval.start_stamp
    guess = gtsam.Pose3(gtsam.Rot3(), latest.pose.rotation().unrotate(latest.velocity * dt))
    sigma_r = config.fallback_rotation_sigma * np.sqrt(dt)
    sigma_t = config.fallback_velocity_sigma * dt
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_r] * 3 + [sigma_t] * 3))
    keys = X(interval.start), X(interval.end)
    interval.factors.add(gtsam.BetweenFactorPose3(*keys, guess, noise))
