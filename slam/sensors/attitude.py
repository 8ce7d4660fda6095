"""AHRS attitude: a rotation prior on the keyframe at its stamp, and roll, pitch (and yaw, when
trusted) at start-up."""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from slam.config import SlamConfig
from slam.measurements import Attitude
from slam.sensors.base import Context, Keyframe, Sensor, rotation_prior
from slam.validation import (
    check_covariance,
    check_enabled,
    check_frame,
    check_quaternion,
    check_sigmas,
)


def validate(config: SlamConfig, attitude: Attitude) -> None:
    check_enabled(config.attitude.enabled, "attitude")
    check_frame(config, attitude.frame_id, config.attitude.frame_id)
    check_quaternion("quaternion_xyzw", attitude.quaternion_xyzw)
    if attitude.covariance is not None:
        covariance = check_covariance("covariance", attitude.covariance, 3)
        check_sigmas("covariance", covariance, config.attitude.sigma_bounds, "rad")


def attitude_to_base(attitude: Attitude, frames: dict[str, gtsam.Pose3]) -> gtsam.Rot3:
    """The sensor's orientation in ENU -> base_link's."""
    x, y, z, w = attitude.quaternion_xyzw
    world_sensor = gtsam.Rot3.Quaternion(w, x, y, z)
    return world_sensor.compose(frames[attitude.frame_id].rotation().inverse())


class AttitudeSensor(Sensor):
    def __init__(self, config: SlamConfig, frames: dict[str, gtsam.Pose3], graph) -> None:
        super().__init__(config, frames, graph)
        self._latest: Attitude | None = None

    def process(self, attitude: Attitude, context: Context) -> None:
        self._latest = attitude
        if not context.initialized:
            context.startup.attitude = attitude

    def keyframe_factors(self, keyframe: Keyframe, context: Context) -> None:
        attitude = self._latest
        config = self.config.attitude
        if attitude is None or abs(attitude.stamp - keyframe.stamp) > config.max_time_offset:
            return
        covariance = (
            np.asarray(attitude.covariance)
            if attitude.covariance is not None
            else np.diag(np.square(config.default_sigma_rad))
        ) * config.correlation_inflation**2
        if not config.use_yaw:
            covariance[2, 2] = 1e4  # roll and pitch only: yaw left to the other sensors
        # Covariance is about the sensor axes; the factor's tangent is about base_link axes.
        rotation = self.frames[config.frame_id].rotation().matrix()
        base_covariance = rotation @ covariance @ rotation.T
        rotation = attitude_to_base(attitude, self.frames)
        keyframe.add_rebuildable(rotation_prior, X(keyframe.index), rotation, base_covariance)
        context.ledger.accept(attitude)
