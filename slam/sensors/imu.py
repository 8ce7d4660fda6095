"""IMU samples: preintegrated between keyframes (GTSAM's CombinedImuFactor), and the source of
roll and pitch at start-up when no AHRS is there."""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from slam.config import SlamConfig
from slam.hull import level_factors, sideslip_factor
from slam.measurements import ImuSample
from slam.sensors.base import Context, Interval, Keyframe, Sensor, Startup
from slam.sensors.odometry import velocity_from_odometry
from slam.validation import (
    IMU_GAP,
    Refusal,
    check_enabled,
    check_frame,
    check_magnitude,
    check_vector,
    plainly_within,
)


def validate(config: SlamConfig, sample: ImuSample) -> None:
    imu = config.imu
    check_enabled(imu.enabled, "imu")
    check_frame(config, sample.frame_id, imu.frame_id)
    if plainly_within(sample.accel, imu.max_specific_force) and plainly_within(
        sample.gyro, imu.max_angular_rate
    ):
        return
    check_vector("accel", sample.accel, 3)
    check_vector("gyro", sample.gyro, 3)
    check_magnitude("accel", sample.accel, imu.max_specific_force, "m/s^2")
    check_magnitude("gyro", sample.gyro, imu.max_angular_rate, "rad/s")


def imu_params(config: SlamConfig, frames: dict[str, gtsam.Pose3]):
    """Preintegration parameters of the vessel's IMU (noise model, mount)."""
    noise = config.imu.noise
    params = gtsam.PreintegrationCombinedParams.MakeSharedU(noise.gravity)
    params.setGyroscopeCovariance(np.eye(3) * noise.gyro_noise_density**2)
    params.setAccelerometerCovariance(np.eye(3) * noise.accel_noise_density**2)
    params.setIntegrationCovariance(np.eye(3) * noise.integration_sigma**2)
    params.setBiasOmegaCovariance(np.eye(3) * noise.gyro_bias_random_walk**2)
    params.setBiasAccCovariance(np.eye(3) * noise.accel_bias_random_walk**2)
    params.setBodyPSensor(frames[config.imu.frame_id])
    return params


def gravity_roll_pitch(
    config: SlamConfig, frames: dict[str, gtsam.Pose3], startup: Startup
) -> tuple[float, float] | None:
    """Roll and pitch of base_link from the specific force at (near) rest, which points up;
    None until enough samples are in."""
    if len(startup.imu) < config.estimator.initialization.gravity_alignment_samples:
        return None
    imu_rotation = frames[config.imu.frame_id].rotation().matrix()
    force = imu_rotation @ np.mean([s.accel for s in startup.imu], axis=0)
    roll = float(np.arctan2(force[1], force[2]))
    pitch = float(np.arctan2(-force[0], np.hypot(force[1], force[2])))
    return roll, pitch


class ImuSensor(Sensor):
    """The preintegration since the latest keyframe; each sample held until the next."""

    def __init__(self, config: SlamConfig, frames: dict[str, gtsam.Pose3], graph) -> None:
        super().__init__(config, frames, graph)
        self.params = imu_params(config, frames)
        self.last: ImuSample | None = None
        self._integrated_until: float | None = None
        self._broken = False
        self._pim: gtsam.PreintegratedCombinedMeasurements | None = None

    def process(self, sample: ImuSample, context: Context) -> None:
        if not context.initialized:
            most = self.config.estimator.initialization.startup_imu_samples
            context.startup.keep_imu(sample, most)
            self.last = sample
            return
        self.integrate_to(sample.stamp, context)
        self.last = sample
        context.ledger.accept(sample)

    def start(self, stamp: float, bias: gtsam.imuBias.ConstantBias) -> None:
        self._integrated_until = stamp
        self._pim = gtsam.PreintegratedCombinedMeasurements(self.params, bias)

    @property
    def integrated_until(self) -> float | None:
        return self._integrated_until

    def integrate_to(self, stamp: float, context: Context) -> None:
        """Hold the last sample (zero-order) from where integration stopped up to `stamp`."""
        if self.last is None or self._integrated_until is None:
            return
        dt = stamp - self._integrated_until
        if dt <= 0:
            return
        if stamp - self.last.stamp > self.config.imu.max_sample_gap:
            self._broken = True
            context.ledger.refuse(self.last, Refusal(IMU_GAP, f"no IMU sample for {dt:.3f} s"))
        else:
            self._pim.integrateMeasurement(self.last.accel, self.last.gyro, dt)
        self._integrated_until = stamp

    def keyframe_factors(self, keyframe: Keyframe, context: Context) -> None:
        """The hull's own kinematics at each keyframe (slam.hull): little sideslip where no
        AHRS measures the yaw; without an IMU or AHRS, level and at its waterline."""
        vessel, attitude = self.config.vessel, self.config.attitude
        heading_measured = attitude.enabled and attitude.use_yaw
        # Odometry alone measures the hull's sway itself (and its velocity is a leaf).
        if vessel.sideslip_sigma is not None and not (
            heading_measured or velocity_from_odometry(self.config)
        ):
            keyframe.add_rebuildable(sideslip_factor, vessel.sideslip_sigma, keyframe.index)
        if not (self.config.imu.enabled or self.config.attitude.enabled):
            level_factors(vessel, keyframe)

    def break_chain(self) -> None:
        """Leave the motion to the next keyframe unmeasured (a GPS reset frees it)."""
        self._broken = True

    def _measured(self) -> bool:
        return self._pim is not None and self._pim.deltaTij() > 0 and not self._broken

    def predict(self, latest, now, bias) -> gtsam.NavState | None:
        if not self._measured():
            return None
        return self._pim.predict(gtsam.NavState(latest.pose, latest.velocity), bias)

    def position_covariance(self, rotation: np.ndarray) -> np.ndarray | None:
        """The preintegrated position covariance in map axes (None: nothing integrated)."""
        if self._pim is None or self._pim.deltaTij() <= 0:
            return None
        return rotation @ self._pim.preintMeasCov()[3:6, 3:6] @ rotation.T

    def angular_rate(self, bias: gtsam.imuBias.ConstantBias) -> np.ndarray:
        """Bias-corrected angular rate of base_link (rad/s, base_link axes) now."""
        if self.last is None:
            return np.zeros(3)
        rotation = self.frames[self.config.imu.frame_id].rotation()
        return rotation.rotate(self.last.gyro - bias.gyroscope())

    def motion_factors(self, interval: Interval) -> bool:
        """The IMU factor; without one, random walks keep bias and velocity determined."""
        k, j = interval.start, interval.end
        if self._measured():
            interval.factors.add(
                gtsam.CombinedImuFactor(X(k), V(k), X(j), V(j), B(k), B(j), self._pim)
            )
            return True
        dt = interval.end_stamp - interval.start_stamp
        if self.config.imu.enabled:
            interval.factors.add(self._bias_walk(k, j, dt))
        if velocity_from_odometry(self.config):
            return False  # the odometry's velocity prior, or the fallback model, holds V(j)
        velocity_walk = gtsam.noiseModel.Isotropic.Sigma(
            3, self.config.estimator.fallback_velocity_sigma * np.sqrt(dt)
        )
        interval.factors.add(gtsam.BetweenFactorVector(V(k), V(j), np.zeros(3), velocity_walk))
        return False

    def _bias_walk(self, k: int, j: int, dt: float) -> gtsam.BetweenFactorConstantBias:
        noise = self.config.imu.noise
        walk = gtsam.noiseModel.Diagonal.Sigmas(
            np.sqrt(dt)
            * np.array([noise.accel_bias_random_walk] * 3 + [noise.gyro_bias_random_walk] * 3)
        )
        return gtsam.BetweenFactorConstantBias(B(k), B(j), gtsam.imuBias.ConstantBias(), walk)

    def keyframe_done(self, stamp: float, bias: gtsam.imuBias.ConstantBias) -> None:
        self._pim.resetIntegrationAndSetBias(bias)
        self._broken = False
