"""Where the first keyframe goes: position, attitude and velocity, with their uncertainty, from
what the sensors saw before it (`Startup`). No I/O.

With fixes: on a fix, once fixes span `min_fix_span`; yaw from the AHRS, else a receiver
heading, else the course between the first and the latest fix once they are
`min_course_baseline` apart. Without GPS (disabled, or no fix for `gps_wait`): at the map
origin (or near a configured datum), yaw from the AHRS or 0.

No start waits for ever, nor without saying why (`Startup.waiting`): without an IMU (disabled,
or no sample for `gps_wait`) the vessel starts level, as a boat is to first order; without an
IMU yaw matters to nothing but the lever arm, so a GPS-only vessel starts at its first fix;
with an IMU but no heading source, a start that has waited `gps_wait` for the course baseline
takes the yaw it has with the uncertainty it has (`course_yaw_sigma_max`, or unknown at rest).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from slam.config import SlamConfig
from slam.measurements import GpsFix, Measurement
from slam.sensors.attitude import attitude_to_base
from slam.sensors.base import Startup
from slam.sensors.gps import antenna_ground_velocity, heading_to_yaw
from slam.sensors.imu import gravity_roll_pitch

UNKNOWN_YAW_SIGMA = np.pi  # rad: a yaw that nothing has measured yet


@dataclass(frozen=True)
class InitialState:
    """The first keyframe's state at `stamp` (s since epoch) and its prior's sigmas."""

    stamp: float
    pose: gtsam.Pose3
    velocity: np.ndarray
    rotation_sigmas: tuple[float, float, float]  # rad, about base_link's axes
    position_sigma: float  # m
    velocity_sigma: float  # m/s
    georeferenced: bool  # tied to WGS84 (by this fix, or by a configured datum)
    fix: tuple[GpsFix, np.ndarray] | None = None  # the fix it sits on, and its antenna in map


def initial_state(
    config: SlamConfig,
    frames: dict[str, gtsam.Pose3],
    startup: Startup,
    measurement: Measurement,
    has_datum: bool,
) -> InitialState | None:
    """The state to start from now that `measurement` is processed, or None to wait."""
    if startup.first_stamp is None:
        startup.first_stamp = measurement.stamp
    init = config.estimator.initialization
    waited = measurement.stamp - startup.first_stamp
    roll_pitch = _roll_pitch(config, frames, startup, waited > init.gps_wait)
    if roll_pitch is None:
        needed = init.gravity_alignment_samples
        startup.waiting = f"waiting for gravity: {len(startup.imu)} of {needed} IMU samples"
        return None
    if startup.fixes:
        return _on_gps(config, frames, startup, measurement, roll_pitch, waited > init.gps_wait)
    if not config.gps.enabled or waited > init.gps_wait:
        return _without_gps(config, frames, startup, measurement.stamp, roll_pitch, has_datum)
    startup.waiting = (
        f"waiting for a GPS fix: {waited:.1f} of {init.gps_wait} s, then starting without"
    )
    return None


def prior_factors(
    config: SlamConfig, state: InitialState, bias: gtsam.imuBias.ConstantBias
) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """The first keyframe's priors (pose, velocity, and IMU bias with an IMU) and its values."""
    noise = config.imu.noise
    pose_sigmas = [*state.rotation_sigmas, *[state.position_sigma] * 3]
    bias_sigmas = [noise.initial_accel_bias_sigma] * 3 + [noise.initial_gyro_bias_sigma] * 3
    factors = gtsam.NonlinearFactorGraph()
    factors.add(
        gtsam.PriorFactorPose3(X(0), state.pose, gtsam.noiseModel.Diagonal.Sigmas(pose_sigmas))
    )
    velocity_noise = gtsam.noiseModel.Isotropic.Sigma(3, state.velocity_sigma)
    factors.add(gtsam.PriorFactorVector(V(0), state.velocity, velocity_noise))
    values = gtsam.Values()
    values.insert(X(0), state.pose)
    values.insert(V(0), state.velocity)
    if config.imu.enabled:
        bias_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array(bias_sigmas))
        factors.add(gtsam.PriorFactorConstantBias(B(0), bias, bias_noise))
        values.insert(B(0), bias)
    return factors, values


def _roll_pitch(config, frames, startup: Startup, waited: bool) -> tuple[float, float] | None:
    if startup.attitude is not None:
        rotation = attitude_to_base(startup.attitude, frames)
        return float(rotation.roll()), float(rotation.pitch())
    if not config.imu.enabled or (waited and not startup.imu):
        return 0.0, 0.0
    return gravity_roll_pitch(config, frames, startup)


def _dead_reckons(config, startup: Startup) -> bool:
    """Whether motion will be measured in the vessel's frame (IMU samples, odometry), which a
    wrong start yaw would turn the wrong way; without, yaw is only the lever arm's."""
    return bool(config.imu.enabled and startup.imu) or config.odometry.enabled


def _start_yaw(config, frames, startup: Startup, baseline: np.ndarray, last: GpsFix, waited):
    """Yaw (rad ENU) and its sigma at a start on GPS, or None while nothing gives it."""
    init = config.estimator.initialization
    if startup.attitude is not None and config.attitude.use_yaw:
        yaw = float(attitude_to_base(startup.attitude, frames).yaw())
        return yaw, float(config.attitude.default_sigma_rad[2]) * init.heading_sigma_inflation
    if last.heading_deg is not None and config.gps.use_heading:
        sigma_deg = last.heading_sigma_deg or config.gps.default_heading_sigma_deg
        yaw_sigma = float(np.radians(sigma_deg)) * init.heading_sigma_inflation
        return heading_to_yaw(config, last.heading_deg), yaw_sigma
    distance = float(np.linalg.norm(baseline[:2]))
    # Cross-track noise of the two fixes; a baseline within 3 of it is noise, not a course.
    cross_track = float(np.sqrt(np.trace(np.asarray(last.covariance)[:2, :2])))
    needed = max(init.min_course_baseline, 3.0 * cross_track)
    if distance < needed and _dead_reckons(config, startup) and not waited:
        startup.waiting = (
            f"waiting for heading: {distance:.1f} of {needed:.1f} m travelled, or a heading source"
        )
        return None
    if distance < needed:  # waited: yaw as well as it is known, which may be not at all
        return 0.0, UNKNOWN_YAW_SIGMA
    # The course's sigma over the baseline, doubled for unmodelled sway.
    yaw_sigma = np.clip(
        2.0 * cross_track / distance, init.course_yaw_sigma_min, init.course_yaw_sigma_max
    )
    return float(np.arctan2(baseline[1], baseline[0])), float(yaw_sigma)


def _start_velocity(config, first, last) -> tuple[np.ndarray, float]:
    """Velocity (m/s, map) at a start on GPS and its sigma."""
    (first_fix, first_pos), (last_fix, last_pos) = first, last
    dt = last_fix.stamp - first_fix.stamp
    init = config.estimator.initialization
    if dt <= 0 and (last_fix.speed_mps is None or not config.gps.use_velocity):
        return np.zeros(3), init.initial_velocity_sigma  # one fix: no velocity yet
    if last_fix.speed_mps is not None and config.gps.use_velocity:
        # Doppler beats differencing two fixes (the lever arm's share is left to the first
        # keyframes' velocity factors, hence the doubled sigma).
        ground = antenna_ground_velocity(config, last_fix)
        return np.append(ground.value, 0.0), max(2.0 * float(np.sqrt(ground.variance.max())), 0.05)
    sigma = np.sqrt(np.trace(np.asarray(last_fix.covariance))) * 2.0 / dt
    return (last_pos - first_pos) / dt, max(init.initial_velocity_sigma, float(sigma))


def _on_gps(config, frames, startup: Startup, measurement, roll_pitch, waited: bool):
    (first, first_pos), (last, last_pos) = startup.fixes[0], startup.fixes[-1]
    if measurement is not last:
        return None  # initialize exactly at a fix
    span, needed = last.stamp - first.stamp, config.estimator.initialization.min_fix_span
    if span < needed and _dead_reckons(config, startup):  # else nothing needs a second fix
        startup.waiting = f"waiting for fixes to span {needed} s ({span:.1f} s so far)"
        return None
    yaw = _start_yaw(config, frames, startup, last_pos - first_pos, last, waited)
    if yaw is None:
        return None
    velocity, velocity_sigma = _start_velocity(config, startup.fixes[0], startup.fixes[-1])
    rotation = gtsam.Rot3.Ypr(yaw[0], roll_pitch[1], roll_pitch[0])
    lever_arm = frames[config.gps.frame_id].translation()
    sigma = config.estimator.initialization.roll_pitch_sigma
    return InitialState(
        stamp=last.stamp,
        pose=gtsam.Pose3(rotation, last_pos - rotation.rotate(lever_arm)),
        velocity=velocity,
        rotation_sigmas=(sigma, sigma, yaw[1]),
        position_sigma=float(np.sqrt(np.max(np.linalg.eigvalsh(last.covariance)))),
        velocity_sigma=velocity_sigma,
        georeferenced=True,
        fix=(last, last_pos),
    )


def _without_gps(config, frames, startup, stamp, roll_pitch, has_datum: bool) -> InitialState:
    init = config.estimator.initialization
    attitude = startup.attitude
    yaw = float(attitude_to_base(attitude, frames).yaw()) if attitude is not None else 0.0
    yaw_sigma = init.attitude_yaw_sigma if attitude is not None else init.gauge_yaw_sigma
    # With a configured datum but no fix the vessel could be anywhere near it.
    position_sigma = init.datum_position_sigma if has_datum else init.initial_position_sigma
    rotation = gtsam.Rot3.Ypr(yaw, roll_pitch[1], roll_pitch[0])
    return InitialState(
        stamp=stamp,
        pose=gtsam.Pose3(rotation, np.zeros(3)),
        velocity=np.zeros(3),
        rotation_sigmas=(init.roll_pitch_sigma, init.roll_pitch_sigma, yaw_sigma),
        position_sigma=position_sigma,
        velocity_sigma=init.initial_velocity_sigma,
        georeferenced=has_datum,
    )
