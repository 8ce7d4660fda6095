"""The estimator: measurements in, one at a time; an iSAM2 graph of keyframes out. No I/O.

Keyframe k holds X(k) (Pose3 of base_link in map), V(k) (velocity in map, m/s) and B(k) (IMU
bias). Between keyframes: a CombinedImuFactor from preintegrated IMU samples, a BetweenFactorPose3
from external odometry, or a weak fallback motion model when neither covers the interval. On a
keyframe: GPS factors (lever arm, robust kernel, chi-square gated) and an AHRS rotation prior.

Measurements pass through a reorder buffer (`EstimatorConfig.lag`) and are processed strictly in
capture-time order, so late and shuffled arrivals give the same graph as in-order ones.
"""

from __future__ import annotations

import logging
import time
from collections import Counter, deque
from dataclasses import dataclass, field

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, L, V, X
from scipy.stats import chi2

from slam.config import SlamConfig
from slam.geodesy import Datum, LocalFrame
from slam.landmarks import (
    AMBIGUOUS,
    MOVING,
    STATIC,
    Landmark,
    LandmarkBook,
    Observation,
)
from slam.measurements import (
    Attitude,
    Decision,
    FeatureArray,
    GpsFix,
    ImuSample,
    Measurement,
    Odometry,
    kind_name,
)
from slam.odometry import OdometryAccumulator
from slam.placement import (
    LiveDetection,
    MotionState,
    PoseEstimate,
    WaitingFrames,
    imu_params,
    observe,
    place_frame,
    predict,
    vessel_frames,
)
from slam.reorder import ReorderBuffer
from slam.validation import (
    GPS_OUTLIER,
    IMU_GAP,
    NOT_GEOREFERENCED,
    NOT_INITIALIZED,
    OPTIMIZER_FAILURE,
    Refusal,
    check_time,
    validate,
)

log = logging.getLogger(__name__)

# How recently a GPS fix must have been used for GPS, not IMU samples, to time the keyframes.
GPS_LIVE_WINDOW = 1.0  # s
# Variance (rad^2, (m/s)^2) on an axis a factor does not observe: effectively unconstrained.
UNOBSERVED_VARIANCE = 1e4


@dataclass
class KeyframeTiming:
    keyframe: int
    stamp: float
    update_seconds: float
    factors: int


@dataclass(frozen=True)
class _GnssMotion:
    """Heading or ground velocity from the receiver, waiting for the keyframe at its fix."""

    stamp: float
    value: np.ndarray  # heading: [yaw of base_link, rad ENU]; velocity: [v_east, v_north] m/s
    variance: np.ndarray  # per component


@dataclass
class _PendingFix:
    stamp: float
    antenna_map: np.ndarray  # measured antenna position in map ENU
    covariance: np.ndarray  # 3x3, map ENU
    predicted_antenna: np.ndarray  # predicted antenna position at the fix's stamp


@dataclass
class _StartupData:
    """What the estimator has seen before it can place its first keyframe."""

    imu: deque = field(default_factory=lambda: deque(maxlen=200))
    attitude: Attitude | None = None
    fixes: list[tuple[GpsFix, np.ndarray]] = field(default_factory=list)
    first_stamp: float | None = None


def world_covariance(pose: gtsam.Pose3, tangent_covariance: np.ndarray) -> np.ndarray:
    """GTSAM's body-tangent Pose3 covariance (rx ry rz x y z) -> map axes (x y z rx ry rz)."""
    rotation = pose.rotation().matrix()
    jacobian = np.zeros((6, 6))
    jacobian[:3, 3:] = rotation  # translation perturbation R*dv
    jacobian[3:, :3] = rotation  # rotation perturbation R*dw
    return jacobian @ tangent_covariance @ jacobian.T


class Estimator:
    """Incremental factor-graph estimator for one vessel. Feed it with `add`, read it any time."""

    def __init__(self, config: SlamConfig) -> None:
        self.config = config
        self._buffer = ReorderBuffer(config.estimator.lag)
        self._frames = vessel_frames(config)
        self._lever_arm = self._frames[config.gps.frame_id].translation()
        self._imu_params = imu_params(config, self._frames)
        self._gate = float(chi2.ppf(config.gps.gate_probability, 3))
        self.local_frame: LocalFrame | None = None
        if config.datum.latitude_deg is not None:
            self.local_frame = LocalFrame(
                Datum(
                    config.datum.latitude_deg, config.datum.longitude_deg, config.datum.altitude_m
                )
            )
        self._isam = self._new_isam()
        self._good_values = gtsam.Values()
        self._graph_all = gtsam.NonlinearFactorGraph()
        self._startup = _StartupData()
        self._odometry = OdometryAccumulator(config.odometry)
        self._initialized = False
        self._k = -1
        self.keyframe_stamps: list[float] = []
        self.decisions: list[Decision] = []
        self.counts: Counter = Counter()
        self.timings: list[KeyframeTiming] = []
        self.filtered: list[PoseEstimate] = []
        self.inputs_used: Counter = Counter()
        self._georeferenced = False
        self._last_fix_used: float = float("-inf")
        self._rejecting_since: float | None = None
        self._pending_fixes: list[_PendingFix] = []
        self._pending_heading: _GnssMotion | None = None
        self._pending_velocity: _GnssMotion | None = None
        self._latest_attitude: Attitude | None = None
        self._last_imu: ImuSample | None = None
        self._integrated_until: float | None = None
        self._imu_broken = False
        self._now = float("-inf")
        self.landmarks = LandmarkBook(config.landmarks)
        self.associations: list[tuple[float, int, int]] = []  # (stamp, feature index, landmark)
        self._pending_landmarks: list[tuple[Landmark, Observation, bool]] = []
        # landmark id -> (update, factor count, marginal): for association, and for queries
        self._landmark_cache: dict[int, tuple[int, int, np.ndarray]] = {}
        self._query_marginals: dict[int, tuple[int, int, np.ndarray]] = {}
        self._landmark_slots: list[tuple[int, Landmark, int]] = []
        self._graph_positions: dict[int, list[int]] = {}
        self._updates = 0  # iSAM2 updates so far: the version of everything derived from it
        self._smoothed_cache: tuple[int, gtsam.Values | None] = (-1, None)
        self._mapped_cache: tuple[int, dict] = (-1, {})
        self.refusals: Counter = Counter()  # reason -> count, kept as refusals happen
        self._last_landmark_keyframe: tuple[float, np.ndarray] | None = None
        # Newest feature frame per detector still in the buffer, and its placement once asked.
        self._waiting_frames = WaitingFrames()

    # ------------------------------------------------------------------ public API

    def add(self, measurement: Measurement, received_at: float | None = None) -> Decision:
        """Queue one measurement and process whatever the reorder lag releases.

        `received_at` (s since epoch) enables the future-stamp check. Returns the immediate
        decision: refused (malformed, too old, from the future) or queued. Later refusals (a GPS
        outlier, an optimizer failure) are appended to `decisions`.
        """
        decision = self.queue(measurement, received_at)
        self.process_ready()
        return decision

    def queue(self, measurement: Measurement, received_at: float | None = None) -> Decision:
        """Validate and buffer one measurement without processing anything: a service that must
        answer queries between the steps calls `process_ready` itself. The processing order is
        the capture order either way, so the result does not depend on when it is called."""
        kind = kind_name(measurement)
        try:
            validate(self.config, measurement)
            check_time(self.config, measurement, received_at, self._buffer)
        except Refusal as refusal:
            return self._refuse(measurement, refusal)
        self._buffer.push(measurement)
        self.counts[f"{kind}_queued"] += 1
        if isinstance(measurement, FeatureArray):
            self._waiting_frames.offer(measurement)
        return Decision(measurement.stamp, kind, True, "queued")

    def process_ready(self, limit: int | None = None) -> int:
        """Process the measurements the reorder lag has released, in capture order; at most
        `limit` of them. Returns how many were processed."""
        processed = 0
        for ready in self._buffer.pop_ready():
            self._process(ready)
            processed += 1
            if limit is not None and processed >= limit:
                break
        return processed

    def flush(self) -> None:
        """Process everything still held in the reorder buffer (end of a recording, shutdown)."""
        for ready in self._buffer.drain():
            self._process(ready)
        last = self._integrated_until
        if self._initialized and last is not None and last > self.keyframe_stamps[-1] + 1e-3:
            self._add_keyframe(last)
        self._query_marginals.clear()  # the final map with every marginal current
        self._mapped_cache = (-1, {})

    @property
    def initialized(self) -> bool:
        return self._initialized

    @property
    def updates(self) -> int:
        """iSAM2 updates so far: the version of every estimate derived from the graph."""
        return self._updates

    @property
    def map_version(self) -> tuple[int, int]:
        """Changes whenever the map may have: an iSAM2 update moves landmarks, a processed frame
        adds observations, tentatives and tracks (none of which needs an update)."""
        return self._updates, self.counts["features_used"]

    @property
    def georeferenced(self) -> bool:
        """Whether the map frame is tied to WGS84 by GPS (not only by a configured datum)."""
        return self._georeferenced

    def frame(self, name: str) -> gtsam.Pose3:
        """A sensor frame's pose in base_link (the vessel config's static transforms)."""
        return self._frames[name]

    @property
    def newest_stamp(self) -> float:
        """The newest capture time seen (s since epoch): "now" in sensor time."""
        return self._buffer.watermark

    @property
    def processed_until(self) -> float:
        """The capture time (s since epoch) of the measurement processed last."""
        return self._now

    def pending(self) -> list[Measurement]:
        """The measurements the reorder lag still holds, in capture order."""
        return self._buffer.pending()

    @property
    def num_keyframes(self) -> int:
        return self._k + 1

    def latest(self) -> PoseEstimate | None:
        """The newest keyframe's estimate with its marginal covariance."""
        return self.filtered[-1] if self.filtered else None

    def trajectory(self) -> list[tuple[float, gtsam.Pose3]]:
        """The smoothed trajectory: every keyframe's current (iSAM2) estimate."""
        if not self._initialized:
            return []
        estimate = self._smoothed()
        return [(stamp, estimate.atPose3(X(k))) for k, stamp in enumerate(self.keyframe_stamps)]

    def _smoothed(self) -> gtsam.Values:
        # A full back-substitution: the per-update estimate stops where the wildfire threshold
        # says changes are small, and those small changes add up along a long graph.
        if self._smoothed_cache[0] != self._updates:
            self._smoothed_cache = (self._updates, self._isam.calculateBestEstimate())
        return self._smoothed_cache[1]

    def filtered_trajectory(self) -> list[tuple[float, gtsam.Pose3]]:
        """Each keyframe as first estimated, using only measurements up to its own stamp."""
        return [(p.stamp, p.pose) for p in self.filtered]

    def factor_graph(self) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """Every factor accepted so far and the current estimate (for a batch re-solve)."""
        return self._accepted_factors(), self._smoothed()

    def _accepted_factors(self) -> gtsam.NonlinearFactorGraph:
        """Every factor in the graph now: removed (moving-landmark) factors leave holes."""
        accepted = gtsam.NonlinearFactorGraph()
        for index in range(self._graph_all.size()):
            if self._graph_all.exists(index):
                accepted.push_back(self._graph_all.at(index))
        return accepted

    def predict(self, stamp: float) -> PoseEstimate | None:
        """Pose at `stamp`, propagated with IMU samples (processed and still buffered) from the
        latest keyframe: the fresh pose an autopilot wants between keyframes."""
        state = self.motion_state()
        if state is None:
            return None
        samples = [m for m in self._buffer.pending() if isinstance(m, ImuSample)]
        return predict(self._imu_params, state, samples, stamp)

    def motion_state(self) -> MotionState | None:
        """The latest optimized state, carried to the capture time processed last."""
        latest = self.latest()
        if latest is None:
            return None
        return MotionState(
            latest,
            self._predicted_nav(),
            self._bias,
            self._now,
            self._last_imu,
            self._velocity_cov.copy(),
        )

    def live_detections(self) -> list[LiveDetection]:
        """Each detector's newest frame not yet processed (held by the reorder lag), placed with
        `predict` and associated against the current map without changing it. The graph takes
        the frame in `lag` seconds later; until then this is how the map shows it."""
        return self._waiting_frames.live(self._now, self._place_waiting)

    def _place_waiting(self, array: FeatureArray) -> list[LiveDetection]:
        estimate = self.predict(array.stamp)
        if estimate is None or not self._initialized:
            return []
        return place_frame(
            self.config, self._frames, self.landmarks, self.mapped_landmarks(), estimate, array
        )

    def status(self) -> dict:
        return {
            "initialized": self._initialized,
            "georeferenced": self._georeferenced,
            "keyframes": self.num_keyframes,
            "buffered": len(self._buffer),
            "caught_up": not self._buffer.has_ready(),  # everything released is processed
            "watermark": self._buffer.watermark,
            "processed_until": self._now,
            "inputs_used": sorted(k for k, v in self.inputs_used.items() if v),
            "mode": "+".join(sorted(k for k, v in self.inputs_used.items() if v)) or "none",
            "counts": dict(self.counts),
            "refusals": dict(self.refusals),
            "landmarks": dict(Counter(lm.state for lm in self.landmarks.live())),
        }

    # ------------------------------------------------------------------ intake

    def _refuse(self, measurement: Measurement, refusal: Refusal, **extra) -> Decision:
        kind = kind_name(measurement)
        if isinstance(measurement, FeatureArray):
            extra.setdefault("detector", measurement.detector)
        decision = Decision(measurement.stamp, kind, False, refusal.reason, refusal.detail, extra)
        self.decisions.append(decision)
        self.refusals[refusal.reason] += 1
        self.counts[f"{kind}_refused"] += 1
        log.info("refused %s at %.3f: %s", kind, measurement.stamp, refusal)
        return decision

    def _accept(self, measurement: Measurement, **extra) -> None:
        kind = kind_name(measurement)
        self.counts[f"{kind}_used"] += 1
        self.inputs_used[kind] += 1
        if kind != "imu":
            self.decisions.append(Decision(measurement.stamp, kind, True, "used", extra=extra))

    def _process(self, measurement: Measurement) -> None:
        self._now = measurement.stamp
        try:
            match measurement:
                case ImuSample():
                    self._process_imu(measurement)
                case Attitude():
                    self._process_attitude(measurement)
                case GpsFix():
                    self._process_gps(measurement)
                case Odometry():
                    self._process_odometry(measurement)
                case FeatureArray():
                    self._process_features(measurement)
                    return  # features time their own keyframes
        except Refusal as refusal:
            self._refuse(measurement, refusal)
            return
        if not self._initialized:
            self._try_initialize(measurement)
        elif self._keyframe_due(measurement):
            self._add_keyframe(measurement.stamp)

    # ------------------------------------------------------------------ per sensor

    def _process_imu(self, sample: ImuSample) -> None:
        if not self._initialized:
            self._startup.imu.append(sample)
            self._last_imu = sample
            return
        self._integrate_to(sample.stamp)
        self._last_imu = sample
        self._accept(sample)

    def _integrate_to(self, stamp: float) -> None:
        """Hold the last IMU sample (zero-order) from where integration stopped up to `stamp`."""
        if self._last_imu is None or self._integrated_until is None:
            return
        dt = stamp - self._integrated_until
        if dt <= 0:
            return
        if stamp - self._last_imu.stamp > self.config.imu.max_sample_gap:
            self._imu_broken = True
            self._refuse(self._last_imu, Refusal(IMU_GAP, f"no IMU sample for {dt:.3f} s"))
        else:
            self._pim.integrateMeasurement(self._last_imu.accel, self._last_imu.gyro, dt)
        self._integrated_until = stamp

    def _process_attitude(self, attitude: Attitude) -> None:
        self._latest_attitude = attitude
        if not self._initialized:
            self._startup.attitude = attitude

    def _process_odometry(self, odom: Odometry) -> None:
        self._odometry.add(odom)
        if self._initialized:
            self._accept(odom)

    def _process_gps(self, fix: GpsFix) -> None:
        if self.local_frame is None:
            if self._initialized:
                raise Refusal(NOT_GEOREFERENCED, "map started without GPS and has no datum")
            self.local_frame = LocalFrame(
                Datum(fix.latitude_deg, fix.longitude_deg, fix.altitude_m)
            )
            log.info("map datum set at first fix: %s", self.local_frame.datum)
        antenna = self.local_frame.to_map(fix.latitude_deg, fix.longitude_deg, fix.altitude_m)
        covariance = np.asarray(fix.covariance, dtype=float)
        if not self._initialized:
            self._startup.fixes.append((fix, antenna))
            return
        self._integrate_to(fix.stamp)
        # Heading and Doppler velocity do not share the position's multipath: kept either way.
        self._take_gnss_motion(fix)
        predicted, predicted_cov = self._predict_antenna()
        innovation = antenna - predicted
        nis = float(innovation @ np.linalg.solve(predicted_cov + covariance, innovation))
        if nis > self._gate and not self._gate_reset_due(fix.stamp):
            if self._rejecting_since is None:
                self._rejecting_since = fix.stamp
            raise Refusal(
                GPS_OUTLIER,
                f"innovation {np.linalg.norm(innovation):.2f} m, NIS {nis:.1f} > gate "
                f"{self._gate:.1f}",
            )
        self._rejecting_since = None
        self._pending_fixes.append(_PendingFix(fix.stamp, antenna, covariance, predicted))
        self._last_fix_used = fix.stamp
        self._accept(fix, nis=nis)

    def _take_gnss_motion(self, fix: GpsFix) -> None:
        config = self.config.gps
        if config.use_heading and fix.heading_deg is not None:
            sigma = np.radians(fix.heading_sigma_deg or config.default_heading_sigma_deg)
            value = np.array([self._heading_to_yaw(fix.heading_deg)])
            self._pending_heading = _GnssMotion(fix.stamp, value, np.array([sigma**2]))
            self.counts["gps_heading_received"] += 1
        if config.use_velocity and fix.speed_mps is not None:
            self._pending_velocity = self._ground_velocity(fix)
            self.counts["gps_velocity_received"] += 1

    def _heading_to_yaw(self, heading_deg: float) -> float:
        """True heading of the antenna baseline (clockwise from north) -> base_link ENU yaw."""
        yaw = np.pi / 2 - np.radians(heading_deg) - np.radians(self.config.gps.heading_offset_deg)
        return float(np.arctan2(np.sin(yaw), np.cos(yaw)))

    def _antenna_ground_velocity(self, fix: GpsFix) -> _GnssMotion:
        """The antenna's over-ground velocity from speed and course. Below `min_course_speed`
        the course is noise: the velocity is then only known to be about as small as the
        reported speed."""
        config = self.config.gps
        if fix.course_deg is not None and fix.speed_mps >= config.min_course_speed:
            course = np.radians(fix.course_deg)
            value = fix.speed_mps * np.array([np.sin(course), np.cos(course)])
            return _GnssMotion(fix.stamp, value, np.full(2, config.velocity_sigma**2))
        variance = np.full(2, config.velocity_sigma**2 + fix.speed_mps**2)
        return _GnssMotion(fix.stamp, np.zeros(2), variance)

    def _ground_velocity(self, fix: GpsFix) -> _GnssMotion:
        """The antenna's over-ground velocity carried to base_link (minus the lever arm's
        rotation-induced part)."""
        antenna = self._antenna_ground_velocity(fix)
        pose = self._predicted_nav().pose()
        omega = (
            self._frames[self.config.imu.frame_id]
            .rotation()
            .rotate(self._last_imu.gyro - self._bias.gyroscope())
            if self._last_imu is not None
            else np.zeros(3)
        )
        lever_velocity = pose.rotation().rotate(np.cross(omega, self._lever_arm))
        return _GnssMotion(fix.stamp, antenna.value - lever_velocity[:2], antenna.variance)

    def _gate_reset_due(self, stamp: float) -> bool:
        """After a long run of rejections the estimate, not the receiver, is the likely culprit."""
        since = self._rejecting_since
        return since is not None and stamp - since > self.config.gps.gate_reset_after

    # ------------------------------------------------------------------ landmarks

    def _process_features(self, array: FeatureArray) -> None:
        if not self._initialized:
            raise Refusal(NOT_INITIALIZED, "no pose yet to place the detections from")
        self._integrate_to(array.stamp)
        pose = self._predicted_nav().pose()
        detector = self.config.detectors[array.detector]
        observations = [
            self._observation(array, i, pose)
            for i, feature in enumerate(array.features)
            if feature.confidence >= detector.min_confidence
        ]
        book = self.landmarks
        matches = book.associate(observations, self._static_estimate)
        factors_allowed = self._landmark_factors_allowed(array.stamp, pose)
        for observation, match in zip(observations, matches, strict=True):
            movable = observation.object_class in detector.movable_classes
            if match == AMBIGUOUS:
                self.counts["detections_ambiguous"] += 1
                self.associations.append((array.stamp, observation.index, AMBIGUOUS))
                continue
            if match is None:
                landmark = book.new_landmark(observation)
            else:
                landmark = book.landmarks[match]
                book.record(landmark, observation)
            self.associations.append((array.stamp, observation.index, landmark.id))
            self._advance(landmark, observation, movable, factors_allowed)
        book.expire(array.stamp)
        self._accept(array, detections=len(observations))
        self._keep_most_informative()
        if self._pending_landmarks:
            self._add_landmark_factors_at(array.stamp, pose)

    def _advance(
        self, landmark: Landmark, observation: Observation, movable: bool, factors_allowed: bool
    ) -> None:
        """What one more observation does to a tentative, static or moving object."""
        book, config = self.landmarks, self.config.landmarks
        if landmark.state == MOVING:
            book.update_track(landmark, observation)
            landmark.keyframes.append(self._k)  # an odometry-moving edge of the graph
        elif landmark.state == STATIC:
            if book.is_moving(landmark, movable):
                self._make_moving(landmark)
            elif factors_allowed:
                self._pending_landmarks.append((landmark, observation, False))
        elif book.recent_observations(landmark, observation.stamp) >= config.confirm_observations:
            span = observation.stamp - landmark.first_seen
            if book.is_moving(landmark, movable):
                book.start_track(landmark)
            elif not movable or span >= config.movable_confirm_time:
                # Confirmed: only now does the object touch the graph.
                landmark.state = STATIC
                self._pending_landmarks.append((landmark, observation, True))

    def _keep_most_informative(self) -> None:
        """At most `max_factors_per_keyframe` re-observations per keyframe, the most precise
        ones: every landmark factor links a keyframe to an old variable, and many of them make
        the Bayes tree dense and each update slow. New landmarks always get their first factor."""
        limit = self.config.landmarks.max_factors_per_keyframe
        new = [entry for entry in self._pending_landmarks if entry[2]]
        again = [entry for entry in self._pending_landmarks if not entry[2]]
        if len(again) <= limit:
            return
        again.sort(key=lambda entry: np.linalg.det(entry[1].body_covariance))
        self.counts["landmark_factors_skipped"] += len(again) - limit
        self._pending_landmarks = new + again[:limit]

    def _observation(self, array: FeatureArray, index: int, pose: gtsam.Pose3) -> Observation:
        """A detection in base_link and in map, with the latest keyframe's pose covariance."""
        return observe(self.config, self._frames, array, index, pose, self.latest().covariance)

    def mapped_landmarks(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Every static landmark's position and marginal covariance (map frame)."""
        # Every map, obstacle and graph query asks; the answer changes only with an update.
        if self._mapped_cache[0] != self._updates:
            self._mapped_cache = (
                self._updates,
                {
                    lm.id: self._static_estimate(lm, self._query_marginals)
                    for lm in self.landmarks.live(STATIC)
                },
            )
        return self._mapped_cache[1]

    def _static_estimate(
        self, landmark: Landmark, cache: dict | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Current position and marginal covariance of a mapped landmark. A marginal costs about
        a millisecond, so it is recomputed when the landmark has new factors or about every
        `marginal_refresh` updates; in between it can only over-state the uncertainty slightly
        (other landmarks' observations shrink it through the poses). `flush` refreshes all.

        Association uses its own cache, queries theirs (`cache`): the moment a query arrives
        must not change what the estimator decides, or a live run would differ from its replay.
        """
        cache = self._landmark_cache if cache is None else cache
        key = L(landmark.id)
        factors = len(landmark.factor_indices)
        cached = cache.get(landmark.id)
        refresh = self.config.landmarks.marginal_refresh
        age = 0 if cached is None else self._updates - cached[0]
        # Each landmark refreshes at its own phase of the cycle, so that one query does not pay
        # for them all at once (they were cached together); at twice the period regardless.
        due = (
            age >= refresh and (self._updates + landmark.id) % refresh == 0
        ) or age >= 2 * refresh
        if cached is None or cached[1] != factors or due:
            cached = (self._updates, factors, self._isam.marginalCovariance(key))
            cache[landmark.id] = cached
        return self._isam.calculateEstimatePoint3(key), cached[2]

    def _landmark_factors_allowed(self, stamp: float, pose: gtsam.Pose3) -> bool:
        """Thesis "minimum feature distance" as a rate limit on landmark keyframes."""
        last = self._last_landmark_keyframe
        if last is None:
            return True
        config = self.config.landmarks
        travelled = float(np.linalg.norm(pose.translation() - last[1]))
        return travelled >= config.min_travel or stamp - last[0] >= config.max_interval

    def _add_landmark_factors_at(self, stamp: float, pose: gtsam.Pose3) -> None:
        self._last_landmark_keyframe = (stamp, pose.translation())
        if stamp - self.keyframe_stamps[-1] > 1e-3:
            self._add_keyframe(stamp)  # the landmark factors ride on this keyframe's update
            return
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._add_landmark_factors(self._k)
        self._run_update(self._k, self.keyframe_stamps[-1], new_keyframe=False)

    def _add_landmark_factors(self, j: int) -> None:
        kernel = gtsam.noiseModel.mEstimator.Huber.Create(self.config.landmarks.robust_kernel_width)
        for landmark, observation, new in self._pending_landmarks:
            body = observation.body_position
            distance = float(np.linalg.norm(body))
            bearing = gtsam.Unit3(body)
            # Cartesian covariance -> (bearing tangent, range): J = [B^T / r; d^T].
            jacobian = np.vstack([bearing.basis().T / distance, body / distance])
            covariance = jacobian @ observation.body_covariance @ jacobian.T
            noise = gtsam.noiseModel.Robust.Create(
                kernel, gtsam.noiseModel.Gaussian.Covariance(covariance)
            )
            position = self._new_factors.size()
            self._new_factors.add(
                gtsam.BearingRangeFactor3D(X(j), L(landmark.id), bearing, distance, noise)
            )
            self._landmark_slots.append((position, landmark, j))
            if new:
                initial, _ = landmark.tentative_estimate()
                self._new_values.insert(L(landmark.id), initial)
        self._pending_landmarks = []

    def _make_moving(self, landmark: Landmark) -> None:
        """A mapped object turned out to move: its factors leave iSAM2 and it becomes a track."""
        key = L(landmark.id)
        mean, _ = self._static_estimate(landmark)
        # A weak prior keeps the now factor-less variable determined; it constrains nothing else.
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.PriorFactorPoint3(key, mean, gtsam.noiseModel.Isotropic.Sigma(3, 1e3)))
        self._isam.update(graph, gtsam.Values(), landmark.factor_indices)
        for position in self._graph_positions.pop(landmark.id, []):
            self._graph_all.remove(position)
        self._graph_all.push_back(graph)
        self._updates += 1
        self.counts["landmark_factors_removed"] += len(landmark.factor_indices)
        landmark.factor_indices = []
        self.landmarks.start_track(landmark)
        log.info(
            "landmark %d (%s) is moving: factors removed, now a track",
            landmark.id,
            landmark.object_class,
        )

    # ------------------------------------------------------------------ prediction

    def _predicted_nav(self) -> gtsam.NavState:
        latest = self.latest()
        nav = gtsam.NavState(latest.pose, latest.velocity)
        if self._pim.deltaTij() > 0 and not self._imu_broken:
            return self._pim.predict(nav, self._bias)
        if self._odometry.covers(latest.stamp, self._now):
            delta, _ = self._odometry.relative_motion(self._now)
            return gtsam.NavState(latest.pose.compose(delta), latest.velocity)
        dt = self._now - latest.stamp
        return gtsam.NavState(
            gtsam.Pose3(latest.pose.rotation(), latest.position + latest.velocity * dt),
            latest.velocity,
        )

    def _predict_antenna(self) -> tuple[np.ndarray, np.ndarray]:
        """Predicted antenna position in map at the current processing time, and its covariance."""
        latest = self.latest()
        nav = self._predicted_nav()
        dt = self._now - latest.stamp
        covariance = latest.covariance[:3, :3] + self._velocity_cov * dt * dt
        if self._pim.deltaTij() > 0:
            rotation = latest.pose.rotation().matrix()
            covariance = covariance + rotation @ self._pim.preintMeasCov()[3:6, 3:6] @ rotation.T
        else:
            covariance = covariance + np.eye(3) * (
                self.config.estimator.fallback_velocity_sigma**2 * dt
            )
        antenna = nav.pose().transformFrom(self._lever_arm)
        return antenna, covariance

    # ------------------------------------------------------------------ initialization

    def _try_initialize(self, measurement: Measurement) -> None:
        startup = self._startup
        if startup.first_stamp is None:
            startup.first_stamp = measurement.stamp
        roll_pitch = self._startup_roll_pitch()
        if roll_pitch is None:
            return
        if startup.fixes:
            self._try_initialize_on_gps(measurement, roll_pitch)
        elif not self.config.gps.enabled or self._gps_wait_over(measurement.stamp):
            self._initialize_without_gps(measurement.stamp, roll_pitch)

    def _gps_wait_over(self, stamp: float) -> bool:
        return stamp - self._startup.first_stamp > 10.0

    def _startup_roll_pitch(self) -> tuple[float, float] | None:
        startup = self._startup
        if startup.attitude is not None:
            rotation = self._attitude_to_base(startup.attitude)
            return float(rotation.roll()), float(rotation.pitch())
        if not self.config.imu.enabled:
            return 0.0, 0.0
        if len(startup.imu) < self.config.estimator.initialization.gravity_alignment_samples:
            return None
        # Specific force at (near) rest points up: roll and pitch from its direction in base_link.
        imu_rotation = self._frames[self.config.imu.frame_id].rotation().matrix()
        force = imu_rotation @ np.mean([s.accel for s in startup.imu], axis=0)
        roll = float(np.arctan2(force[1], force[2]))
        pitch = float(np.arctan2(-force[0], np.hypot(force[1], force[2])))
        return roll, pitch

    def _try_initialize_on_gps(
        self, measurement: Measurement, roll_pitch: tuple[float, float]
    ) -> None:
        fixes = self._startup.fixes
        (first, first_pos), (last, last_pos) = fixes[0], fixes[-1]
        if measurement is not last or last.stamp - first.stamp < 1.0:
            return  # initialize exactly at a fix, after at least 1 s of fixes
        stamp = last.stamp
        displacement = last_pos - first_pos
        baseline = float(np.linalg.norm(displacement[:2]))
        init = self.config.estimator.initialization
        if self._startup.attitude is not None and self.config.attitude.use_yaw:
            yaw = float(self._attitude_to_base(self._startup.attitude).yaw())
            yaw_sigma = float(self.config.attitude.default_sigma_rad[2]) * 3
        elif last.heading_deg is not None and self.config.gps.use_heading:
            yaw = self._heading_to_yaw(last.heading_deg)
            sigma_deg = last.heading_sigma_deg or self.config.gps.default_heading_sigma_deg
            yaw_sigma = float(np.radians(sigma_deg)) * 3
        elif baseline >= init.min_course_baseline:
            yaw = float(np.arctan2(displacement[1], displacement[0]))
            # Cross-track noise of the two fixes over the baseline, doubled for unmodelled sway.
            cross_track = np.sqrt(np.trace(np.asarray(last.covariance)[:2, :2]))
            yaw_sigma = float(np.clip(2.0 * cross_track / baseline, 0.02, 0.6))
        else:
            return
        dt = last.stamp - first.stamp
        velocity = displacement / dt
        sigma = np.sqrt(np.trace(np.asarray(last.covariance))) * 2.0 / dt
        velocity_sigma = max(init.initial_velocity_sigma, float(sigma))
        if last.speed_mps is not None and self.config.gps.use_velocity:
            # Doppler beats differencing two fixes (the lever arm's share is left to the
            # first keyframes' velocity factors, hence the doubled sigma).
            ground = self._antenna_ground_velocity(last)
            velocity = np.append(ground.value, 0.0)
            velocity_sigma = max(2.0 * float(np.sqrt(ground.variance.max())), 0.05)
        rotation = gtsam.Rot3.Ypr(yaw, roll_pitch[1], roll_pitch[0])
        position = last_pos - rotation.rotate(self._lever_arm)
        position_sigma = float(np.sqrt(np.max(np.linalg.eigvalsh(last.covariance))))
        self._georeferenced = True
        self._start(
            stamp,
            gtsam.Pose3(rotation, position),
            velocity,
            [0.02, 0.02, yaw_sigma],
            position_sigma,
            velocity_sigma,
        )
        # The fix the first keyframe sits on is a measurement too.
        self._pending_fixes.append(
            _PendingFix(last.stamp, last_pos, np.asarray(last.covariance), last_pos)
        )
        self._last_fix_used = last.stamp
        self._accept(last)
        self._add_keyframe_factors_only()

    def _initialize_without_gps(self, stamp: float, roll_pitch: tuple[float, float]) -> None:
        attitude = self._startup.attitude
        yaw = float(self._attitude_to_base(attitude).yaw()) if attitude is not None else 0.0
        rotation = gtsam.Rot3.Ypr(yaw, roll_pitch[1], roll_pitch[0])
        init = self.config.estimator.initialization
        # With a configured datum but no fix the vessel could be anywhere near it.
        position_sigma = 1000.0 if self.local_frame is not None else init.initial_position_sigma
        self._georeferenced = self.local_frame is not None
        self._start(
            stamp,
            gtsam.Pose3(rotation, np.zeros(3)),
            np.zeros(3),
            [0.02, 0.02, 0.02 if attitude is not None else 0.01],
            position_sigma,
            init.initial_velocity_sigma,
        )
        self._add_keyframe_factors_only()

    def _start(
        self,
        stamp: float,
        pose: gtsam.Pose3,
        velocity: np.ndarray,
        rotation_sigmas: list[float],
        position_sigma: float,
        velocity_sigma: float,
    ) -> None:
        noise = self.config.imu.noise
        pose_noise = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([*rotation_sigmas, position_sigma, position_sigma, position_sigma])
        )
        velocity_noise = gtsam.noiseModel.Isotropic.Sigma(3, velocity_sigma)
        bias_noise = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([noise.initial_accel_bias_sigma] * 3 + [noise.initial_gyro_bias_sigma] * 3)
        )
        self._k = 0
        self._bias = gtsam.imuBias.ConstantBias()
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._new_factors.add(gtsam.PriorFactorPose3(X(0), pose, pose_noise))
        self._new_factors.add(gtsam.PriorFactorVector(V(0), velocity, velocity_noise))
        self._new_factors.add(gtsam.PriorFactorConstantBias(B(0), self._bias, bias_noise))
        self._new_values.insert(X(0), pose)
        self._new_values.insert(V(0), velocity)
        self._new_values.insert(B(0), self._bias)
        self.keyframe_stamps.append(stamp)
        self._initialized = True
        self._integrated_until = stamp
        self._pim = gtsam.PreintegratedCombinedMeasurements(self._imu_params, self._bias)
        self._velocity_cov = np.eye(3) * velocity_sigma**2
        self._odometry.reset(stamp)
        # Provisional estimate so that predictions work before the first update returns.
        self.filtered.append(PoseEstimate(stamp, pose, velocity, np.eye(6), 0))
        log.info(
            "initialized at %.3f: position %s yaw %.1f deg",
            stamp,
            np.round(pose.translation(), 2),
            np.degrees(pose.rotation().yaw()),
        )

    # ------------------------------------------------------------------ keyframes

    def _keyframe_due(self, measurement: Measurement) -> bool:
        policy = self.config.estimator.keyframes
        stamp = measurement.stamp
        elapsed = stamp - self.keyframe_stamps[-1]
        if elapsed < 1e-3:
            return False
        gps_live = stamp - self._last_fix_used < GPS_LIVE_WINDOW
        if gps_live and not isinstance(measurement, GpsFix):
            # Key on GPS fixes while they flow, so the freshest fix needs no time shift; only a
            # forced keyframe can come between them (checked only once it is within reach).
            if elapsed >= policy.max_interval + 0.5:
                return True
            reach = elapsed * (np.linalg.norm(self.latest().velocity) + 1.0)
            return reach >= policy.max_distance and self._travelled() >= policy.max_distance
        if elapsed >= policy.max_interval:
            return True
        travelled = self._travelled()
        return travelled >= policy.max_distance or (
            elapsed >= policy.min_interval and travelled >= policy.min_distance
        )

    def _travelled(self) -> float:
        return float(np.linalg.norm(self._predicted_nav().position() - self.latest().position))

    def _add_keyframe(self, stamp: float) -> None:
        self._integrate_to(stamp)
        k, j = self._k, self._k + 1
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        predicted = self._predicted_nav()
        self._new_values.insert(X(j), predicted.pose())
        self._new_values.insert(V(j), predicted.velocity())
        self._new_values.insert(B(j), self._bias)
        self._add_motion_factors(k, j, stamp)
        self._k = j
        self.keyframe_stamps.append(stamp)
        self._add_keyframe_factors_only()

    def _add_motion_factors(self, k: int, j: int, stamp: float) -> None:
        dt = stamp - self.keyframe_stamps[k]
        imu_ok = self._pim.deltaTij() > 0 and not self._imu_broken
        if imu_ok:
            self._new_factors.add(
                gtsam.CombinedImuFactor(X(k), V(k), X(j), V(j), B(k), B(j), self._pim)
            )
        else:
            noise = self.config.imu.noise
            walk = gtsam.noiseModel.Diagonal.Sigmas(
                np.sqrt(dt)
                * np.array([noise.accel_bias_random_walk] * 3 + [noise.gyro_bias_random_walk] * 3)
            )
            self._new_factors.add(
                gtsam.BetweenFactorConstantBias(B(k), B(j), gtsam.imuBias.ConstantBias(), walk)
            )
            velocity_walk = gtsam.noiseModel.Isotropic.Sigma(
                3, self.config.estimator.fallback_velocity_sigma * np.sqrt(dt)
            )
            self._new_factors.add(gtsam.BetweenFactorVector(V(k), V(j), np.zeros(3), velocity_walk))
        odometry_ok = self._odometry.covers(self.keyframe_stamps[k], stamp)
        if odometry_ok:
            delta, covariance = self._odometry.relative_motion(stamp)
            self._new_factors.add(
                gtsam.BetweenFactorPose3(
                    X(k), X(j), delta, gtsam.noiseModel.Gaussian.Covariance(covariance)
                )
            )
        if not imu_ok and not odometry_ok:
            # Nothing measured the motion: a weak constant-velocity prior keeps X(j) determined.
            latest = self.latest()
            guess = gtsam.Pose3(gtsam.Rot3(), latest.pose.rotation().unrotate(latest.velocity * dt))
            sigma_r = self.config.estimator.fallback_rotation_sigma * np.sqrt(dt)
            sigma_t = self.config.estimator.fallback_velocity_sigma * dt
            noise_model = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_r] * 3 + [sigma_t] * 3))
            self._new_factors.add(gtsam.BetweenFactorPose3(X(k), X(j), guess, noise_model))

    def _add_keyframe_factors_only(self) -> None:
        """Attach GPS, attitude and landmarks to the newest keyframe, then one iSAM2 update."""
        j = self._k
        stamp = self.keyframe_stamps[j]
        self._add_gps_factor(j, stamp)
        self._add_gnss_motion_factors(j, stamp)
        self._add_attitude_factor(j, stamp)
        self._add_landmark_factors(j)
        self._run_update(j, stamp, new_keyframe=True)

    def _run_update(self, j: int, stamp: float, new_keyframe: bool) -> None:
        started = time.perf_counter()
        try:
            result = self._isam.update(self._new_factors, self._new_values)
            self._record_landmark_factors(result)
            self._after_update(j, stamp, time.perf_counter() - started)
        except RuntimeError as error:
            self._recover(error, new_keyframe)

    def _record_landmark_factors(self, result: gtsam.ISAM2Result) -> None:
        indices = result.getNewFactorsIndices()
        offset = self._graph_all.size()
        for position, landmark, j in self._landmark_slots:
            landmark.factor_indices.append(int(indices[position]))
            landmark.keyframes.append(j)
            self._graph_positions.setdefault(landmark.id, []).append(offset + position)
        self._landmark_slots = []

    def _add_gps_factor(self, j: int, stamp: float) -> None:
        if not self._pending_fixes:
            return
        nav = self._predicted_nav() if j > 0 else None
        keyframe_antenna = nav.pose().transformFrom(self._lever_arm) if nav is not None else None
        information = np.zeros((3, 3))
        weighted = np.zeros(3)
        for fix in self._pending_fixes:
            # Carry each fix forward to the keyframe's stamp by the IMU-predicted antenna motion.
            shift = (
                (keyframe_antenna - fix.predicted_antenna) if keyframe_antenna is not None else 0
            )
            fix_information = np.linalg.inv(fix.covariance)
            information += fix_information
            weighted += fix_information @ (fix.antenna_map + shift)
        measured = np.linalg.solve(information, weighted)
        span = stamp - self._pending_fixes[0].stamp
        # The shift is only as good as the velocity it was predicted with.
        covariance = np.linalg.inv(information) + self._velocity_cov * span * span
        self._new_factors.add(
            gtsam.GPSFactorArm(X(j), measured, self._lever_arm, self._gps_noise(covariance))
        )
        self._pending_fixes = []

    def _add_gnss_motion_factors(self, j: int, stamp: float) -> None:
        """Receiver heading -> a yaw-only rotation prior; ground velocity -> a horizontal
        velocity prior; each on the keyframe at its fix."""
        window = self.config.gps.max_time_offset
        heading, velocity = self._pending_heading, self._pending_velocity
        self._pending_heading = self._pending_velocity = None
        nav = self._predicted_nav()
        if heading is not None and abs(heading.stamp - stamp) <= window:
            rotation = nav.pose().rotation()
            measured = gtsam.Rot3.Ypr(float(heading.value[0]), rotation.pitch(), rotation.roll())
            # The error is a rotation about the map's vertical, seen in base_link axes: only
            # that direction is observed.
            vertical = rotation.unrotate(np.array([0.0, 0.0, 1.0]))
            covariance = UNOBSERVED_VARIANCE * np.eye(3) - (
                UNOBSERVED_VARIANCE - heading.variance[0]
            ) * np.outer(vertical, vertical)
            self._new_factors.add(
                gtsam.PoseRotationPrior3D(
                    X(j), measured, gtsam.noiseModel.Gaussian.Covariance(covariance)
                )
            )
            self.counts["gps_heading_used"] += 1
            self.inputs_used["gps_heading"] += 1
        if velocity is not None and abs(velocity.stamp - stamp) <= window:
            measured = np.append(velocity.value, nav.velocity()[2])
            covariance = np.diag(np.append(velocity.variance, UNOBSERVED_VARIANCE))
            self._new_factors.add(
                gtsam.PriorFactorVector(
                    V(j), measured, gtsam.noiseModel.Gaussian.Covariance(covariance)
                )
            )
            self.counts["gps_velocity_used"] += 1
            self.inputs_used["gps_velocity"] += 1

    def _gps_noise(self, covariance: np.ndarray) -> gtsam.noiseModel.Base:
        gaussian = gtsam.noiseModel.Gaussian.Covariance(covariance)
        kernel = self.config.gps.robust_kernel
        if kernel == "none":
            return gaussian
        estimator = {
            "huber": gtsam.noiseModel.mEstimator.Huber,
            "cauchy": gtsam.noiseModel.mEstimator.Cauchy,
        }[kernel].Create(self.config.gps.robust_kernel_width)
        return gtsam.noiseModel.Robust.Create(estimator, gaussian)

    def _add_attitude_factor(self, j: int, stamp: float) -> None:
        attitude = self._latest_attitude
        config = self.config.attitude
        if attitude is None or abs(attitude.stamp - stamp) > config.max_time_offset:
            return
        covariance = (
            np.asarray(attitude.covariance)
            if attitude.covariance is not None
            else np.diag(np.square(config.default_sigma_rad))
        ) * config.correlation_inflation**2
        if not config.use_yaw:
            covariance[2, 2] = 1e4  # roll and pitch only: yaw left to the other sensors
        sensor_rotation = self._frames[config.frame_id].rotation()
        # Covariance is about the sensor axes; the factor's tangent is about base_link axes.
        rotation = sensor_rotation.matrix()
        base_covariance = rotation @ covariance @ rotation.T
        self._new_factors.add(
            gtsam.PoseRotationPrior3D(
                X(j),
                self._attitude_to_base(attitude),
                gtsam.noiseModel.Gaussian.Covariance(base_covariance),
            )
        )
        self._accept(attitude)

    def _attitude_to_base(self, attitude: Attitude) -> gtsam.Rot3:
        x, y, z, w = attitude.quaternion_xyzw
        world_sensor = gtsam.Rot3.Quaternion(w, x, y, z)
        return world_sensor.compose(self._frames[attitude.frame_id].rotation().inverse())

    def _after_update(self, j: int, stamp: float, seconds: float) -> None:
        # Only the newest state: a full calculateEstimate per keyframe is O(graph size).
        pose = self._isam.calculateEstimatePose3(X(j))
        covariance = world_covariance(pose, self._isam.marginalCovariance(X(j)))
        self._velocity_cov = self._isam.marginalCovariance(V(j))
        velocity = self._isam.calculateEstimateVector(V(j))
        self._bias = self._isam.calculateEstimateConstantBias(B(j))
        # Only now, with marginals computed, is this update known to be good.
        self._graph_all.push_back(self._new_factors)
        self._good_values.insert(self._new_values)
        self._updates += 1
        if self.filtered and self.filtered[-1].keyframe == j:
            self.filtered.pop()  # the provisional start-up estimate
        self.filtered.append(PoseEstimate(stamp, pose, velocity, covariance, j))
        self.timings.append(KeyframeTiming(j, stamp, seconds, self._new_factors.size()))
        self._pim.resetIntegrationAndSetBias(self._bias)
        self._imu_broken = False
        self._odometry.reset(stamp)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()

    def _recover(self, error: RuntimeError, new_keyframe: bool = True) -> None:
        """iSAM2 threw: rebuild it from the factors accepted so far and drop this update's."""
        log.error(
            "iSAM2 update failed at keyframe %d: %s", self._k, str(error).strip().splitlines()[0:2]
        )
        self.decisions.append(
            Decision(self.keyframe_stamps[-1], "keyframe", False, OPTIMIZER_FAILURE, str(error))
        )
        self.counts["optimizer_failures"] += 1
        self.refusals[OPTIMIZER_FAILURE] += 1
        self._isam = self._new_isam()
        # Initial guesses of every accepted variable are enough to relinearize from.
        self._isam.update(self._accepted_factors(), self._good_values)
        self._updates += 1
        self._landmark_slots = []
        if new_keyframe:
            self.keyframe_stamps.pop()
            self._k -= 1
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()

    # ------------------------------------------------------------------ set-up

    def _new_isam(self) -> gtsam.ISAM2:
        params = gtsam.ISAM2Params()
        # Bias random walks (~1e-6) beside metre-level GPS make the Hessian too ill-conditioned for
        # Cholesky (IndeterminateSystem at b0); QR works on the square-root information instead.
        params.setFactorization("QR")
        params.setRelinearizeThreshold(self.config.estimator.relinearize_threshold)
        params.relinearizeSkip = self.config.estimator.relinearize_skip
        # Check for relinearization only where the update reached, not all of a 10k-keyframe graph.
        params.enablePartialRelinearizationCheck = True
        return gtsam.ISAM2(params)
