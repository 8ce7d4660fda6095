"""GNSS fixes: a lever-arm GPS factor per keyframe (fixes carried to its stamp, chi-square
gated, robust kernel), the receiver's true heading as a yaw prior and its ground velocity as a
horizontal velocity prior; the first fix ties the map frame to WGS84."""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import V, X
from scipy.stats import chi2

from slam.config import SlamConfig
from slam.geodesy import Datum, LocalFrame
from slam.measurements import GpsFix
from slam.sensors.base import Context, Interval, Keyframe, Sensor
from slam.validation import (
    BAD_SHAPE,
    COVARIANCE_ABSURD,
    COVARIANCE_MISSING,
    FIX_QUALITY,
    GPS_OUTLIER,
    GPS_RESET,
    NOT_GEOREFERENCED,
    OUT_OF_BOUNDS,
    Refusal,
    check_covariance,
    check_enabled,
    check_finite,
    check_frame,
    check_vector,
)

log = logging.getLogger(__name__)

# How recently a fix must have been used for fixes, not IMU samples, to time the keyframes.
GPS_LIVE_WINDOW = 1.0  # s
# Variance (rad^2, (m/s)^2) on an axis a factor does not observe: effectively unconstrained.
UNOBSERVED_VARIANCE = 1e4
RESET_POSITION_SIGMA = 1e3  # m: a reset's motion into the keyframe, unconstrained
JACOBIAN_STEP = 1e-4  # rad, m/s: numerical derivative of the antenna prediction
_OPTIONAL_RANGES = (
    ("heading_deg", 0.0, 360.0),
    ("heading_sigma_deg", 1e-6, 180.0),
    ("speed_mps", 0.0, 100.0),
    ("course_deg", 0.0, 360.0),
)


def validate(config: SlamConfig, fix: GpsFix) -> None:
    check_enabled(config.gps.enabled, "gps")
    check_frame(config, fix.frame_id, config.gps.frame_id)
    check_vector("position", np.array([fix.latitude_deg, fix.longitude_deg, fix.altitude_m]), 3)
    if not (-90 <= fix.latitude_deg <= 90 and -180 <= fix.longitude_deg <= 180):
        raise Refusal(
            BAD_SHAPE, f"latitude/longitude out of range: {fix.latitude_deg}, {fix.longitude_deg}"
        )
    if fix.fix_type < config.gps.min_fix_type:
        raise Refusal(FIX_QUALITY, f"fix type {fix.fix_type} < {config.gps.min_fix_type}")
    if fix.covariance is None:
        raise Refusal(COVARIANCE_MISSING, "a GPS fix needs its 3x3 ENU covariance")
    covariance = check_covariance("covariance", fix.covariance, 3)
    sigmas = np.sqrt(np.linalg.eigvalsh(covariance))
    if sigmas.min() < config.gps.min_sigma or sigmas.max() > config.gps.max_sigma:
        raise Refusal(
            COVARIANCE_ABSURD,
            f"sigmas {np.round(sigmas, 4).tolist()} m outside "
            f"[{config.gps.min_sigma}, {config.gps.max_sigma}]",
        )
    for name, low, high in _OPTIONAL_RANGES:
        value = getattr(fix, name)
        if value is not None:
            check_finite(name, np.array([value]))
            if not low <= value <= high:
                raise Refusal(BAD_SHAPE, f"{name} {value} outside [{low}, {high}]")


@dataclass(frozen=True)
class GnssMotion:
    """Heading or ground velocity from the receiver, waiting for the keyframe at its fix."""

    stamp: float
    value: np.ndarray  # heading: [yaw of base_link, rad ENU]; velocity: [v_east, v_north] m/s
    variance: np.ndarray  # per component


@dataclass(frozen=True)
class PendingFix:
    stamp: float
    antenna_map: np.ndarray  # measured antenna position in map ENU
    covariance: np.ndarray  # 3x3, map ENU
    predicted_antenna: np.ndarray  # predicted antenna position at the fix's stamp


def heading_to_yaw(config: SlamConfig, heading_deg: float) -> float:
    """True heading of the antenna baseline (clockwise from north) -> base_link ENU yaw."""
    yaw = np.pi / 2 - np.radians(heading_deg) - np.radians(config.gps.heading_offset_deg)
    return float(np.arctan2(np.sin(yaw), np.cos(yaw)))


def antenna_ground_velocity(config: SlamConfig, fix: GpsFix) -> GnssMotion:
    """The antenna's over-ground velocity from speed and course. Below `min_course_speed` the
    course is noise: the velocity is then only known to be about as small as the speed."""
    gps = config.gps
    if fix.course_deg is not None and fix.speed_mps >= gps.min_course_speed:
        course = np.radians(fix.course_deg)
        value = fix.speed_mps * np.array([np.sin(course), np.cos(course)])
        return GnssMotion(fix.stamp, value, np.full(2, gps.velocity_sigma**2))
    variance = np.full(2, gps.velocity_sigma**2 + fix.speed_mps**2)
    return GnssMotion(fix.stamp, np.zeros(2), variance)


class GpsSensor(Sensor):
    def __init__(self, config: SlamConfig, frames: dict[str, gtsam.Pose3], graph) -> None:
        super().__init__(config, frames, graph)
        self.lever_arm = frames[config.gps.frame_id].translation()
        self._gate = float(chi2.ppf(config.gps.gate_probability, 3))
        self._pending: list[PendingFix] = []
        self._heading: GnssMotion | None = None
        self._velocity: GnssMotion | None = None
        self._last_used = float("-inf")
        self._last_fix: tuple[float, np.ndarray, float] | None = None  # stamp, antenna, sigma
        self._rejecting_since: float | None = None
        self._resetting = False

    # ---------------------------------------------------------------- measurements

    def process(self, fix: GpsFix, context: Context) -> None:
        antenna = self._antenna_in_map(fix, context)
        try:
            self._check_plausible(fix, antenna)
        except Refusal:
            if context.initialized:
                raise
            antenna = self._restart_startup(fix, context)
        if not context.initialized:
            context.startup.fixes.append((fix, antenna))
            self._remember(fix, antenna)
            return
        context.bring_to(fix.stamp)
        # Heading and Doppler velocity do not share the position's multipath: kept either way.
        self._take_motion(fix, context)
        predicted, predicted_cov = self._predict_antenna(context)
        innovation = antenna - predicted
        covariance = np.asarray(fix.covariance, dtype=float)
        nis = float(innovation @ np.linalg.solve(predicted_cov + covariance, innovation))
        health = context.ledger.health
        if nis > self._gate and not self._gate_reset_due(fix.stamp):
            if self._rejecting_since is None:
                self._rejecting_since = fix.stamp
            health["gps_rejected_for_s"] = fix.stamp - self._rejecting_since
            raise Refusal(
                GPS_OUTLIER,
                f"innovation {np.linalg.norm(innovation):.2f} m, NIS {nis:.1f} > gate "
                f"{self._gate:.1f}",
            )
        if nis > self._gate:
            self._reset(fix, context, innovation)
        self._rejecting_since = None
        health["gps_rejected_for_s"] = 0.0
        self._pending.append(PendingFix(fix.stamp, antenna, covariance, predicted))
        self._last_used = fix.stamp
        self._remember(fix, antenna)
        context.ledger.accept(fix, nis=nis)

    def _reset(self, fix: GpsFix, context: Context, innovation: np.ndarray) -> None:
        """PX4 EKF2's GPS reset, as a graph does it: refused for longer than `gate_reset_after`,
        the estimate (not the receiver) has diverged, so the motion since the last keyframe is
        freed (the IMU chain broken there) and the fix enters without a robust kernel: the
        estimate moves to the GPS instead of one fix a while fighting a diverged state."""
        refused = fix.stamp - self._rejecting_since
        detail = (
            f"GPS refused for {refused:.1f} s: reset to the fix at {fix.stamp:.3f} "
            f"(innovation {np.linalg.norm(innovation):.2f} m)"
        )
        log.warning("gps reset: %s", detail)
        context.imu.break_chain()
        self._pending.clear()  # predicted with the diverged state
        self._resetting = True
        context.ledger.failure(fix.stamp, GPS_RESET, detail)
        context.ledger.counts["gps_resets"] += 1
        context.ledger.health["last_gps_reset"] = fix.stamp

    def motion_factors(self, interval: Interval) -> bool:
        """At a reset, the motion into the keyframe is free in position (the rotation carried
        loosely, as the fallback model does); else nothing of GPS's."""
        if not self._resetting:
            return False
        dt = interval.end_stamp - interval.start_stamp
        rotation = self.config.estimator.fallback_rotation_sigma * np.sqrt(dt)
        sigmas = np.array([rotation] * 3 + [RESET_POSITION_SIGMA] * 3)
        noise = gtsam.noiseModel.Diagonal.Sigmas(sigmas)
        keys = X(interval.start), X(interval.end)
        interval.factors.add(gtsam.BetweenFactorPose3(*keys, gtsam.Pose3(), noise))
        return True

    def seed(self, fix: GpsFix, antenna: np.ndarray, context: Context) -> None:
        """The fix the first keyframe sits on is a measurement too."""
        self._pending.append(PendingFix(fix.stamp, antenna, np.asarray(fix.covariance), antenna))
        self._last_used = fix.stamp
        self._remember(fix, antenna)
        context.ledger.accept(fix)

    def _check_plausible(self, fix: GpsFix, antenna: np.ndarray) -> None:
        """Refuse what no boat's receiver can see: far from the datum, or faster than a boat."""
        gps = self.config.gps
        distance = float(np.linalg.norm(antenna[:2]))
        if distance > gps.max_datum_distance:
            raise Refusal(
                OUT_OF_BOUNDS,
                f"fix {distance:.0f} m from the map datum (at most {gps.max_datum_distance:.0f} m)",
                "position",
            )
        if self._last_fix is None:
            return
        stamp, position, sigma = self._last_fix
        elapsed = max(fix.stamp - stamp, 0.0)
        jump = float(np.linalg.norm(antenna[:2] - position[:2]))
        own_sigma = float(np.sqrt(np.linalg.eigvalsh(fix.covariance).max()))
        # Over a second at least: a jump of a few metres between fixes is the gate's to judge.
        if jump > gps.max_speed * max(elapsed, 1.0) + 5.0 * (sigma + own_sigma):
            raise Refusal(
                OUT_OF_BOUNDS,
                f"fix {jump:.1f} m from the last accepted one {elapsed:.2f} s earlier: faster "
                f"than {gps.max_speed} m/s",
                "position",
            )

    def _restart_startup(self, fix: GpsFix, context: Context) -> np.ndarray:
        """Before the start, fixes that disagree beyond physics leave no way to tell the wild one:
        the newest wins (a wild one is outvoted by the next good fix), and so does its datum."""
        log.warning("start-up fixes disagree at %.3f: starting over from this fix", fix.stamp)
        context.startup.fixes.clear()
        self._last_fix = None
        if not context.georeference.configured:
            context.georeference.local_frame = None
        antenna = self._antenna_in_map(fix, context)
        self._check_plausible(fix, antenna)  # still too far from a configured datum: refused
        return antenna

    def _remember(self, fix: GpsFix, antenna: np.ndarray) -> None:
        sigma = float(np.sqrt(np.linalg.eigvalsh(fix.covariance).max()))
        self._last_fix = (fix.stamp, antenna, sigma)

    def _antenna_in_map(self, fix: GpsFix, context: Context) -> np.ndarray:
        georeference = context.georeference
        if georeference.local_frame is None:
            if context.initialized:
                raise Refusal(NOT_GEOREFERENCED, "map started without GPS and has no datum")
            datum = Datum(fix.latitude_deg, fix.longitude_deg, fix.altitude_m)
            georeference.local_frame = LocalFrame(datum)
            log.info("map datum set at first fix: %s", datum)
        return georeference.local_frame.to_map(fix.latitude_deg, fix.longitude_deg, fix.altitude_m)

    def _take_motion(self, fix: GpsFix, context: Context) -> None:
        config = self.config.gps
        ledger = context.ledger
        if config.use_heading and fix.heading_deg is not None:
            sigma = np.radians(fix.heading_sigma_deg or config.default_heading_sigma_deg)
            value = np.array([heading_to_yaw(self.config, fix.heading_deg)])
            self._heading = GnssMotion(fix.stamp, value, np.array([sigma**2]))
            ledger.counts["gps_heading_received"] += 1
        if config.use_velocity and fix.speed_mps is not None:
            self._velocity = self._ground_velocity(fix, context)
            ledger.counts["gps_velocity_received"] += 1

    def _ground_velocity(self, fix: GpsFix, context: Context) -> GnssMotion:
        """The antenna's over-ground velocity carried to base_link (minus the lever arm's
        rotation-induced part)."""
        antenna = antenna_ground_velocity(self.config, fix)
        pose = context.predicted().pose()
        lever_velocity = pose.rotation().rotate(
            np.cross(context.imu.angular_rate(context.bias), self.lever_arm)
        )
        return GnssMotion(fix.stamp, antenna.value - lever_velocity[:2], antenna.variance)

    def _gate_reset_due(self, stamp: float) -> bool:
        """After a long run of rejections the estimate, not the receiver, is the likely culprit."""
        since = self._rejecting_since
        return since is not None and stamp - since > self.config.gps.gate_reset_after

    def _predict_antenna(self, context: Context) -> tuple[np.ndarray, np.ndarray]:
        """Predicted antenna position in map at the current processing time, and its
        covariance."""
        latest = context.latest()
        dt = context.now - latest.stamp
        covariance = latest.covariance[:3, :3] + self._carried_uncertainty(context, latest)
        integrated = context.imu.position_covariance(latest.pose.rotation().matrix())
        if integrated is not None:
            covariance = covariance + integrated
        else:
            sigma = self.config.estimator.fallback_velocity_sigma
            covariance = covariance + np.eye(3) * (sigma**2 * dt)
        antenna = context.predicted().pose().transformFrom(self.lever_arm)
        return antenna, covariance

    def _carried_uncertainty(self, context: Context, latest) -> np.ndarray:
        """What the latest keyframe's rotation and velocity uncertainty become in the antenna
        predicted at `now`, through the prediction's own Jacobian (taken numerically: the
        prediction is the IMU's preintegration, or constant velocity). A heading a few degrees
        off turns a second of IMU motion by as much, and a gate blind to it refuses good fixes."""

        def antenna(pose: gtsam.Pose3, velocity: np.ndarray) -> np.ndarray:
            moved = dataclasses.replace(latest, pose=pose, velocity=velocity)
            return context.predicted(moved).pose().transformFrom(self.lever_arm)

        base = antenna(latest.pose, latest.velocity)
        jacobian = np.zeros((3, 6))
        for axis in range(3):
            turn = gtsam.Rot3.Expmap(np.eye(3)[axis] * JACOBIAN_STEP)  # about a map axis
            turned = gtsam.Pose3(turn.compose(latest.pose.rotation()), latest.position)
            jacobian[:, axis] = (antenna(turned, latest.velocity) - base) / JACOBIAN_STEP
            faster = latest.velocity + np.eye(3)[axis] * JACOBIAN_STEP
            jacobian[:, 3 + axis] = (antenna(latest.pose, faster) - base) / JACOBIAN_STEP
        state = np.zeros((6, 6))
        state[:3, :3] = latest.covariance[3:, 3:]
        state[3:, 3:] = context.velocity_covariance
        return jacobian @ state @ jacobian.T

    def paces_keyframes(self, stamp: float) -> bool:
        # Key on fixes while they flow, so the freshest fix needs no time shift.
        return stamp - self._last_used < GPS_LIVE_WINDOW

    # ---------------------------------------------------------------- factors

    def keyframe_factors(self, keyframe: Keyframe, context: Context) -> None:
        self._position_factor(keyframe, context)
        self._motion_factors(keyframe, context)

    def _position_factor(self, keyframe: Keyframe, context: Context) -> None:
        if not self._pending:
            return
        keyframe_antenna = (
            keyframe.predicted.pose().transformFrom(self.lever_arm) if keyframe.index > 0 else None
        )
        information = np.zeros((3, 3))
        weighted = np.zeros(3)
        for fix in self._pending:
            # Carry each fix forward to the keyframe's stamp by the predicted antenna motion.
            shift = (
                (keyframe_antenna - fix.predicted_antenna) if keyframe_antenna is not None else 0
            )
            fix_information = np.linalg.inv(fix.covariance)
            information += fix_information
            weighted += fix_information @ (fix.antenna_map + shift)
        measured = np.linalg.solve(information, weighted)
        span = keyframe.stamp - self._pending[0].stamp
        # The shift is only as good as the velocity it was predicted with.
        covariance = np.linalg.inv(information) + context.velocity_covariance * span * span
        noise = self._noise(covariance)
        if self._resetting:  # all of it: a reset's fix is the truth the estimate moves to
            noise = gtsam.noiseModel.Gaussian.Covariance(covariance)
            self._resetting = False
        keyframe.factors.add(gtsam.GPSFactorArm(X(keyframe.index), measured, self.lever_arm, noise))
        self._pending = []

    def _motion_factors(self, keyframe: Keyframe, context: Context) -> None:
        """Receiver heading -> a yaw-only rotation prior; ground velocity -> a horizontal
        velocity prior; each on the keyframe at its fix."""
        window = self.config.gps.max_time_offset
        heading, velocity = self._heading, self._velocity
        self._heading = self._velocity = None
        nav = keyframe.predicted
        if heading is not None and abs(heading.stamp - keyframe.stamp) <= window:
            rotation = nav.pose().rotation()
            measured = gtsam.Rot3.Ypr(float(heading.value[0]), rotation.pitch(), rotation.roll())
            # The error is a rotation about the map's vertical, seen in base_link axes: only
            # that direction is observed.
            vertical = rotation.unrotate(np.array([0.0, 0.0, 1.0]))
            covariance = UNOBSERVED_VARIANCE * np.eye(3) - (
                UNOBSERVED_VARIANCE - heading.variance[0]
            ) * np.outer(vertical, vertical)
            keyframe.factors.add(
                gtsam.PoseRotationPrior3D(
                    X(keyframe.index), measured, gtsam.noiseModel.Gaussian.Covariance(covariance)
                )
            )
            context.ledger.use("gps_heading")
        if velocity is not None and abs(velocity.stamp - keyframe.stamp) <= window:
            measured = np.append(velocity.value, nav.velocity()[2])
            covariance = np.diag(np.append(velocity.variance, UNOBSERVED_VARIANCE))
            keyframe.factors.add(
                gtsam.PriorFactorVector(
                    V(keyframe.index), measured, gtsam.noiseModel.Gaussian.Covariance(covariance)
                )
            )
            context.ledger.use("gps_velocity")

    def _noise(self, covariance: np.ndarray) -> gtsam.noiseModel.Base:
        gaussian = gtsam.noiseModel.Gaussian.Covariance(covariance)
        kernel = self.config.gps.robust_kernel
        if kernel == "none":
            return gaussian
        estimator = {
            "huber": gtsam.noiseModel.mEstimator.Huber,
            "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
        }[kernel].Create(self.config.gps.robust_kernel_width)
        return gtsam.noiseModel.Robust.Create(estimator, gaussian)
