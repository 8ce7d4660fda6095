"""External odometry (poses in an odom frame, or body twists): a relative-pose factor between
keyframes, and the prediction between them when no IMU is integrated."""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import V, X

from slam.config import OdometryConfig, SlamConfig
from slam.frames import pose_from
from slam.measurements import Odometry
from slam.sensors.base import Context, Interval, Sensor
from slam.validation import (
    BAD_SHAPE,
    COVARIANCE_MISSING,
    UNKNOWN_FRAME,
    Refusal,
    check_covariance,
    check_enabled,
    check_magnitude,
    check_quaternion,
    check_sigmas,
    check_vector,
)

# ROS orders 6x6 covariances (x y z rx ry rz); GTSAM's Pose3 tangent is (rx ry rz x y z).
_ROS_TO_GTSAM = np.array([3, 4, 5, 0, 1, 2])


def validate(config: SlamConfig, odom: Odometry) -> None:
    check_enabled(config.odometry.enabled, "odometry")
    for name, value, expected in (
        ("frame", odom.frame_id, config.odometry.frame_id),
        ("child frame", odom.child_frame_id, config.odometry.child_frame_id),
    ):
        if value != expected:
            raise Refusal(
                UNKNOWN_FRAME, f"odometry {name} {value!r} is not the configured {expected!r}"
            )
    has_pose = odom.position is not None
    has_twist = odom.linear_velocity is not None
    if not (has_pose or has_twist):
        raise Refusal(BAD_SHAPE, "odometry carries neither a pose nor a twist")
    if has_pose:
        check_vector("position", odom.position, 3)
        check_quaternion("quaternion_xyzw", odom.quaternion_xyzw)
        if odom.pose_covariance is None:
            raise Refusal(COVARIANCE_MISSING, "odometry pose needs its 6x6 covariance")
        covariance = check_covariance("pose_covariance", odom.pose_covariance, 6)
        check_sigmas("pose_covariance", covariance, config.odometry.pose_sigma_bounds, "m|rad")
    if has_twist:
        check_vector("linear_velocity", odom.linear_velocity, 3)
        check_vector("angular_velocity", odom.angular_velocity, 3)
        if odom.twist_covariance is None:
            raise Refusal(COVARIANCE_MISSING, "odometry twist needs its 6x6 covariance")
        covariance = check_covariance("twist_covariance", odom.twist_covariance, 6)
        check_sigmas("twist_covariance", covariance, config.odometry.twist_sigma_bounds, "m|rad/s")
        check_magnitude("linear_velocity", odom.linear_velocity, config.odometry.max_speed, "m/s")
        limit = config.odometry.max_angular_rate
        check_magnitude("angular_velocity", odom.angular_velocity, limit, "rad/s")


class OdometrySensor(Sensor):
    def __init__(self, config: SlamConfig, frames: dict[str, gtsam.Pose3], graph) -> None:
        super().__init__(config, frames, graph)
        self.accumulator = OdometryAccumulator(config.odometry)

    def process(self, odom: Odometry, context: Context) -> None:
        self.accumulator.add(odom)
        if context.initialized:
            context.ledger.accept(odom)

    def start(self, stamp: float, bias) -> None:
        self.accumulator.reset(stamp)

    def predict(self, latest, now, bias) -> gtsam.NavState | None:
        if not self.accumulator.covers(latest.stamp, now):
            return None
        delta, _ = self.accumulator.relative_motion(now)
        return gtsam.NavState(latest.pose.compose(delta), latest.velocity)

    def motion_factors(self, interval: Interval) -> bool:
        if not self.accumulator.covers(interval.start_stamp, interval.end_stamp):
            return False
        delta, covariance = self.accumulator.relative_motion(interval.end_stamp)
        interval.factors.add(
            gtsam.BetweenFactorPose3(
                X(interval.start),
                X(interval.end),
                delta,
                gtsam.noiseModel.Gaussian.Covariance(covariance),
            )
        )
        if velocity_from_odometry(self.config):
            interval.factors.add(self._velocity_prior(interval, delta, covariance))
        return True

    def _velocity_prior(self, interval: Interval, delta: gtsam.Pose3, covariance: np.ndarray):
        """The interval's mean velocity in map axes, as the new keyframe's: its translation over
        its duration, rotated by the start keyframe's attitude. Its covariance (Pose3's tangent
        at the delta, so in the interval's end axes) adds the change in velocity the fallback
        acceleration allows over the interval (mean vs end)."""
        dt = max(interval.end_stamp - interval.start_stamp, 1e-3)
        start = interval.start_pose.rotation()
        velocity = start.rotate(delta.translation()) / dt
        spread = self.config.estimator.fallback_acceleration_sigma**2 * dt
        end = start.compose(delta.rotation()).matrix()
        velocity_covariance = end @ covariance[3:, 3:] @ end.T / dt**2
        noise = gtsam.noiseModel.Gaussian.Covariance(velocity_covariance + np.eye(3) * spread)
        return gtsam.PriorFactorVector(V(interval.end), velocity, noise)

    def keyframe_done(self, stamp: float, bias) -> None:
        self.accumulator.reset(stamp)


def velocity_from_odometry(config: SlamConfig) -> bool:
    """Whether odometry alone measures the motion (no IMU, no GPS): each keyframe's velocity is
    then the odometry's over the interval into it, a leaf variable, and neither a velocity
    random walk nor the sideslip factor ties it to the others. A chain of velocities that
    nothing measures would only make every clique 3 dimensions larger (Victoria Park: iSAM2 on
    the same graph 2.4x slower) and report the speed as zero."""
    return config.odometry.enabled and not config.imu.enabled and not config.gps.enabled


def ros_to_gtsam_covariance(covariance: np.ndarray) -> np.ndarray:
    return covariance[np.ix_(_ROS_TO_GTSAM, _ROS_TO_GTSAM)]


def _nearest_psd(matrix: np.ndarray) -> np.ndarray:
    values, vectors = np.linalg.eigh(0.5 * (matrix + matrix.T))
    return (vectors * np.clip(values, 0.0, None)) @ vectors.T


class OdometryAccumulator:
    """Relative motion of base_link since the last keyframe, from time-ordered odometry."""

    def __init__(self, config: OdometryConfig) -> None:
        self.config = config
        self._last: Odometry | None = None
        self.reset()

    def reset(self, stamp: float | None = None) -> None:
        """Start a new interval at `stamp` (a keyframe), which may lie past the last message."""
        self.delta = gtsam.Pose3()
        self.covariance = np.zeros((6, 6))
        last = self._last
        self.covered_from: float | None = None if last is None else last.stamp
        if last is not None and stamp is not None and stamp > last.stamp:
            self.covered_from = stamp
            if last.linear_velocity is not None:
                # The next increment starts at the last message: pre-subtract the part before stamp.
                ahead, _ = self._twist_increment(last, stamp - last.stamp)
                self.delta = ahead.inverse()

    @property
    def has_data(self) -> bool:
        return self._last is not None

    def add(self, odom: Odometry) -> None:
        if self._last is not None:
            gap = odom.stamp - self._last.stamp
            # A pose still carries the motion across a gap (an EKF publishing at 1-2 Hz); a twist
            # does not.
            poses = self._last.position is not None and odom.position is not None
            limit = self.config.max_pose_gap if poses else self.config.max_interpolation_gap
            if gap > limit:
                # A dropout: the motion across the gap is unknown, so this interval is not covered.
                self.covered_from = None
            else:
                self._compose(*self._increment(self._last, odom))
        self._last = odom
        if self.covered_from is None:
            self.covered_from = odom.stamp
            self.delta, self.covariance = gtsam.Pose3(), np.zeros((6, 6))

    def covers(self, start: float, end: float) -> bool:
        """Whether messages without a dropout span [start, end] (end may be just past the last)."""
        last = self._last
        return (
            last is not None
            and self.covered_from is not None
            and self.covered_from <= start + 1e-6
            and end - last.stamp <= self.config.max_interpolation_gap
        )

    def relative_motion(self, stamp: float) -> tuple[gtsam.Pose3, np.ndarray]:
        """Delta pose from the last reset to `stamp` and its covariance, extrapolated past the last
        message with its twist, and floored so a confident odometry cannot lock the graph."""
        delta, covariance = self.delta, self.covariance
        last = self._last
        if stamp > last.stamp and last.linear_velocity is not None:
            increment, increment_cov = self._twist_increment(last, stamp - last.stamp)
            delta, covariance = self._composed(delta, covariance, increment, increment_cov)
        duration = max(stamp - self.covered_from, 1e-3)
        floor = np.diag(
            [self.config.min_rotation_sigma**2 * duration] * 3
            + [self.config.min_translation_sigma**2 * duration] * 3
        )
        return delta, covariance + floor

    def _compose(self, increment: gtsam.Pose3, increment_covariance: np.ndarray) -> None:
        self.delta, self.covariance = self._composed(
            self.delta, self.covariance, increment, increment_covariance
        )

    @staticmethod
    def _composed(
        delta: gtsam.Pose3,
        covariance: np.ndarray,
        increment: gtsam.Pose3,
        increment_cov: np.ndarray,
    ) -> tuple[gtsam.Pose3, np.ndarray]:
        adjoint = increment.inverse().AdjointMap()
        return delta.compose(increment), adjoint @ covariance @ adjoint.T + increment_cov

    def _increment(self, previous: Odometry, current: Odometry) -> tuple[gtsam.Pose3, np.ndarray]:
        if previous.position is not None and current.position is not None:
            return self._pose_increment(previous, current)
        return self._twist_increment(previous, current.stamp - previous.stamp)

    @staticmethod
    def _twist_increment(odom: Odometry, dt: float) -> tuple[gtsam.Pose3, np.ndarray]:
        xi = np.concatenate([odom.angular_velocity, odom.linear_velocity]) * dt
        covariance = ros_to_gtsam_covariance(odom.twist_covariance) * dt * dt
        return gtsam.Pose3.Expmap(xi), covariance

    @staticmethod
    def _pose_increment(previous: Odometry, current: Odometry) -> tuple[gtsam.Pose3, np.ndarray]:
        start = pose_from(previous.position, previous.quaternion_xyzw)
        end = pose_from(current.position, current.quaternion_xyzw)
        # An EKF's absolute covariance only grows; the part added in between is this step's.
        growth = _nearest_psd(current.pose_covariance - previous.pose_covariance)
        rotation = start.rotation().matrix().T
        body = np.zeros((6, 6))
        body[:3, :3] = rotation
        body[3:, 3:] = rotation
        growth_body = body @ growth @ body.T
        return start.between(end), ros_to_gtsam_covariance(growth_body)
