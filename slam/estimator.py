"""The estimator: measurements in, one at a time; an iSAM2 graph of keyframes out. No I/O.

Keyframe k holds X(k) (Pose3 of base_link in map), V(k) (velocity in map, m/s) and, with an
IMU, B(k) (its bias); keyframes older than `EstimatorConfig.window` are marginalized into a
summary (slam.window). The estimator is the loop around its sensors (`slam.sensors`, one module
per measurement kind): intake into a reorder buffer (`EstimatorConfig.lag`), processing strictly
in capture order (so late and shuffled arrivals give the same graph as in-order ones), the
keyframe policy, one iSAM2 update per keyframe with the factors its sensors added, and recovery
when one fails.
"""

from __future__ import annotations

import logging
import math
import time
from array import array
from collections import deque

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from slam.config import SlamConfig
from slam.frames import vessel_frames, world_covariance
from slam.geodesy import LocalFrame
from slam.graph import Graph
from slam.initialization import InitialState, initial_state, prior_factors
from slam.intake import Ledger, admit, decision_for
from slam.keyframes import VIRTUAL_BIAS, KeyframeSchedule, KeyframeTiming, constant_velocity
from slam.landmarks import LandmarkBook
from slam.measurements import Decision, FeatureArray, ImuSample, Measurement
from slam.placement import (
    LiveDetection,
    MotionState,
    PoseEstimate,
    Propagation,
    SampleTimeline,
)
from slam.reorder import ReorderBuffer, known
from slam.sensors import KINDS, kind_of
from slam.sensors import base as sensor_base
from slam.sensors.ais import (
    AisIdentities,
    AisReport,
    AisTargets,
    mark_estimates,
    vessel_estimates,
)
from slam.sensors.base import Georeference, Interval, Keyframe, Sensor, Startup
from slam.sensors.features import FeatureSensor
from slam.sensors.imu import ImuSensor
from slam.validation import OPTIMIZER_FAILURE, POISON, Refusal
from slam.window import BoundedHistory, OnlineEstimates, is_landmark

log = logging.getLogger(__name__)

IDENTIFY_EVERY = 0.5  # s of capture time between identifications on detections alone


class Estimator:
    """Incremental factor-graph estimator for one vessel. Feed it with `add`, read it any time."""

    def __init__(self, config: SlamConfig) -> None:
        self.config = config
        self.frames = vessel_frames(config)
        self.graph = Graph(config.estimator)
        self.ledger = Ledger(config.estimator.history_kept)  # decisions, counts, refusals
        self.startup = Startup()
        self.georeference = Georeference.from_config(config)
        self.sensors: dict[type, Sensor] = {
            kind.measurement: kind.sensor(config, self.frames, self.graph) for kind in KINDS
        }
        self.imu: ImuSensor = self.sensors[ImuSample]
        self._features: FeatureSensor = self.sensors[FeatureArray]
        self.identities = AisIdentities(config)
        self._identified = float("-inf")  # capture time of the last identification
        self._buffer = ReorderBuffer.from_config(config.estimator)
        self._policy = KeyframeSchedule(config.estimator.keyframes)
        self._pacers = [  # the sensors that may pace keyframes (`Sensor.paces_keyframes`)
            (kind, sensor)
            for kind, sensor in self.sensors.items()
            if type(sensor).paces_keyframes is not Sensor.paces_keyframes
        ]
        self.now = float("-inf")
        self.keyframe_stamps = array("d")  # s since epoch, each keyframe's: 8 bytes, not 32
        self.history = BoundedHistory(config.estimator.window)
        self.filtered = OnlineEstimates()
        # The newest keyframes' update timings, as many as the decision history keeps.
        self.timings: deque[KeyframeTiming] = deque(maxlen=config.estimator.history_kept)
        self.bias = gtsam.imuBias.ConstantBias()
        self.velocity_covariance = np.eye(3)  # (m/s)^2, of the latest keyframe

    def __setstate__(self, state: dict) -> None:
        """Unpickled (a checkpoint): the graph closed the holes removals left; say so."""
        self.__dict__.update(state)
        self._renumbered(self.graph.restored, {})

    # ------------------------------------------------------------------ intake

    def add(self, measurement: Measurement, received_at: float | None = None) -> Decision:
        """Queue one measurement (`received_at`, s since epoch, enables the future-stamp check)
        and process what the reorder lag releases. Returns the immediate decision (refused or
        queued); later ones (a GPS outlier, an optimizer failure) go to `decisions`."""
        decision = self.queue(measurement, received_at)
        self.process_ready()
        return decision

    def queue(self, measurement: Measurement, received_at: float | None = None) -> Decision:
        """Admit and buffer one measurement without processing anything: a service that must
        answer queries between the steps calls `process_ready` itself. The processing order is
        the capture order either way, so the result does not depend on when it is called."""
        refusal = admit(self.config, measurement, received_at, self._buffer)
        if refusal is not None:
            return self.ledger.refuse(measurement, refusal)
        if len(self._buffer.jumps) > self.ledger.counts["clock_jumps"]:
            self.ledger.clock_jump(*self._buffer.jumps[-1])
        self._buffer.push(measurement)
        self.sensors[type(measurement)].queued(measurement)
        self.ledger.counts[f"{kind_of(measurement).name}_queued"] += 1
        return decision_for(measurement, True, "queued")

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
        last = self.imu.integrated_until
        if self.initialized and last is not None and last > self.keyframe_stamps[-1] + 1e-3:
            self._add_keyframe(last)
        self._features.refresh_all()

    def _process(self, measurement: Measurement) -> None:
        self.now = measurement.stamp
        keyframes = self.num_keyframes
        try:
            self._apply(measurement)
        except Exception as error:  # whatever one input breaks is its fault
            self._poisoned(measurement, error, keyframes)

    def _apply(self, measurement: Measurement) -> None:
        sensor = self.sensors[type(measurement)]
        try:
            sensor.process(measurement, self)
        except Refusal as refusal:
            self.ledger.refuse(measurement, refusal)
            return
        if isinstance(measurement, AisReport) or (
            isinstance(measurement, FeatureArray) and self.now >= self._identified + IDENTIFY_EVERY
        ):
            self._identify()
        if not sensor.makes_keyframes:
            return
        if not self.initialized:
            self._try_initialize(measurement)
        elif self._keyframe_due(measurement):
            self._add_keyframe(measurement.stamp)

    def _identify(self) -> None:
        """Which AIS station each mapped vessel is, now: after every report, and after frames of
        detections at most every `IDENTIFY_EVERY` s (both move what is compared; vessels move
        little in between)."""
        frame = self.local_frame
        if frame is None or not self.ais_targets.targets:
            return
        self._identified = self.now
        latest = self.latest()
        mapped = self.mapped_landmarks()
        vessels = vessel_estimates(self.landmarks, mapped, self.now, self.config)
        marks = mark_estimates(self.landmarks, mapped, self.config)
        targets = self.ais_targets.placed(frame, self.now)
        own = None if latest is None else latest.position
        self.identities.update(targets, vessels, marks, own, self.now)
        self._chart(targets)

    def _chart(self, targets) -> None:
        """An aid to navigation matched to a mapped landmark: its charted position a prior on
        it, once (the next update adds it)."""
        aids = {t.mmsi: t for t in targets if t.target.is_aid}
        for lid, mmsi in self.identities.of_landmark.items():
            landmark = self.landmarks.landmarks.get(lid)
            if mmsi in aids and landmark is not None and landmark.charted is None:
                self._features.chart(landmark, mmsi, aids[mmsi].position)

    # ------------------------------------------------------------------ what sensors use

    @property
    def initialized(self) -> bool:
        return bool(self.keyframe_stamps)

    @property
    def keyframe(self) -> int:
        """Index of the newest keyframe (-1 before the first)."""
        return len(self.keyframe_stamps) - 1

    @property
    def keyframe_stamp(self) -> float:
        return self.keyframe_stamps[-1]

    def latest(self) -> PoseEstimate | None:
        """The newest keyframe's estimate with its marginal covariance."""
        return self.filtered[-1] if self.filtered else None

    def predicted(self, latest: PoseEstimate | None = None) -> gtsam.NavState:
        """The latest estimate (or `latest`) carried to `now` by the first sensor that measured
        the motion, else at constant velocity."""
        latest = latest or self.latest()
        for sensor in self.sensors.values():
            nav = sensor.predict(latest, self.now, self.bias)
            if nav is not None:
                return nav
        dt = self.now - latest.stamp
        position = latest.position + latest.velocity * dt
        return gtsam.NavState(gtsam.Pose3(latest.pose.rotation(), position), latest.velocity)

    def bring_to(self, stamp: float) -> None:
        self.imu.integrate_to(stamp, self)

    def add_update(self, stamp: float) -> None:
        """A sensor has factors for `stamp` (a detection frame): on a new keyframe there, or on
        the newest one when it is that recent."""
        if stamp - self.keyframe_stamps[-1] > 1e-3:
            self._add_keyframe(stamp)
            return
        keyframe = self._keyframe_at(self.keyframe, self.keyframe_stamp)
        self._features.keyframe_factors(keyframe, self)
        self._run_update(keyframe, new_keyframe=False)

    # ------------------------------------------------------------------ initialization

    def _try_initialize(self, measurement: Measurement) -> None:
        has_datum = self.georeference.local_frame is not None
        state = initial_state(self.config, self.frames, self.startup, measurement, has_datum)
        if state is None:
            return
        self.georeference.by_gps = state.georeferenced
        keyframe = self._start(state)
        if state.fix is not None:
            self.sensors[type(state.fix[0])].seed(*state.fix, self)
        self._keyframe_factors(keyframe)

    def _start(self, state: InitialState) -> Keyframe:
        """The first keyframe, with its priors; sensors start accumulating from it."""
        factors, values = prior_factors(self.config, state, self.bias)
        self.keyframe_stamps.append(state.stamp)
        self.velocity_covariance = np.eye(3) * state.velocity_sigma**2
        for sensor in self.sensors.values():
            sensor.start(state.stamp, self.bias)
        # Provisional estimate so that predictions work before the first update returns.
        self.filtered.append(PoseEstimate(state.stamp, state.pose, state.velocity, np.eye(6), 0))
        yaw = np.degrees(state.pose.rotation().yaw())
        log.info("initialized at %.3f: position %s yaw %.1f deg", state.stamp, state.pose, yaw)
        return Keyframe(0, state.stamp, self.predicted(), factors, values)

    # ------------------------------------------------------------------ keyframes

    def _keyframe_due(self, measurement: Measurement) -> bool:
        """Asked after every IMU sample: only the sensors that may pace keyframes are asked
        whether they do (the GPS)."""
        elapsed = measurement.stamp - self.keyframe_stamps[-1]
        pacing = [kind for kind, s in self._pacers if s.paces_keyframes(measurement.stamp)]
        paced_elsewhere = bool(pacing) and type(measurement) not in pacing
        speed = math.hypot(*self.latest().velocity)  # per sample: math, not numpy, on 3 floats
        return self._policy.due(elapsed, paced_elsewhere, speed, self._travelled)

    def _travelled(self) -> float:
        return math.dist(self.predicted().position(), self.latest().position)

    def _keyframe_at(self, index: int, stamp: float) -> Keyframe:
        factors, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        return Keyframe(index, stamp, self.predicted(), factors, values)

    def _add_keyframe(self, stamp: float) -> None:
        self.bring_to(stamp)
        k, j = self.keyframe, self.keyframe + 1
        keyframe = self._keyframe_at(j, stamp)
        keyframe.values.insert(X(j), keyframe.predicted.pose())
        keyframe.values.insert(V(j), keyframe.predicted.velocity())
        if self.config.imu.enabled:
            keyframe.values.insert(B(j), self.bias)
        interval = Interval(
            k,
            j,
            self.keyframe_stamps[k],
            stamp,
            keyframe.factors,
            keyframe.values,
            self.latest().pose,
        )
        measured = [sensor.motion_factors(interval) for sensor in self.sensors.values()]
        if not any(measured):
            constant_velocity(
                self.config.estimator, self.latest(), interval, self.config.imu.enabled
            )
        self.keyframe_stamps.append(stamp)
        self._keyframe_factors(keyframe)

    def _keyframe_factors(self, keyframe: Keyframe) -> None:
        """Every sensor's factors on the new keyframe, then one iSAM2 update."""
        for sensor in self.sensors.values():
            sensor.keyframe_factors(keyframe, self)
        self._run_update(keyframe, new_keyframe=True)

    def _run_update(self, keyframe: Keyframe, new_keyframe: bool) -> None:
        started = time.perf_counter()
        try:
            result, offset = self.graph.update(keyframe.factors, keyframe.values)
            for sensor in self.sensors.values():
                sensor.factors_placed(result, offset)
            self._after_update(keyframe, time.perf_counter() - started)
        except RuntimeError as error:
            self._recover(error, keyframe.index if new_keyframe else keyframe.index + 1)

    def _after_update(self, keyframe: Keyframe, seconds: float) -> None:
        j = keyframe.index
        pose_covariance = self.graph.marginal_covariance(X(j))
        self.velocity_covariance = self.graph.marginal_covariance(V(j))
        isam = self.graph.isam  # after the marginals: one may have refactored it (slam.graph)
        # Only the newest state: a full calculateEstimate per keyframe is O(graph size).
        pose = isam.calculateEstimatePose3(X(j))
        covariance = world_covariance(pose, pose_covariance)
        velocity = isam.calculateEstimateVector(V(j))
        if self.config.imu.enabled:
            self.bias = isam.calculateEstimateConstantBias(B(j))
        if not all(np.isfinite(a).all() for a in (pose.matrix(), covariance, velocity)):
            raise RuntimeError(f"the estimate at keyframe {j} is not finite")
        # Only now, with marginals computed, is this update known to be good.
        self.graph.commit(keyframe.factors, keyframe.values, keyframe.recipes)
        if self.filtered and self.filtered[-1].keyframe == j:
            self.filtered.pop()  # the provisional start-up estimate
        self.filtered.append(PoseEstimate(keyframe.stamp, pose, velocity, covariance, j))
        self.timings.append(KeyframeTiming(j, keyframe.stamp, seconds, keyframe.factors.size()))
        sensor_base.keyframe_done_all(self.sensors.values(), keyframe.stamp, self.bias, self.ledger)
        self._bound_graph()

    def _bound_graph(self) -> None:
        """Keyframes that left the window: their poses to the history, their variables out."""
        cut, first = self.history.cut(self.keyframe_stamps), self.history.first_kept
        if cut is None:
            return
        started = time.perf_counter()
        estimate = self.graph.smoothed()
        poses = [estimate.atPose3(X(k)) for k in range(first, cut)]
        old = [key(k) for k in range(first, cut) for key in (X, V, B, VIRTUAL_BIAS)]
        try:
            renumbering, summary = self.graph.marginalize(old, is_landmark)
        except (RuntimeError, ValueError, np.linalg.LinAlgError) as error:
            log.error("marginalizing keyframes %d-%d failed: %s", first, cut - 1, error)
            self.ledger.failure(self.keyframe_stamps[-1], OPTIMIZER_FAILURE, str(error))
            self.history.failed(self.keyframe_stamps[-1])  # the graph is as it was
            return
        self.history.keep(poses, time.perf_counter() - started)
        self._renumbered(renumbering, summary.index_of_keys())
        log.info("keyframes %d-%d marginalized into %d factors", first, cut - 1, len(summary.keys))

    def _recover(self, error: RuntimeError, keyframes: int) -> None:
        """iSAM2 threw (or its estimate is not finite): drop this update's factors."""
        log.error("iSAM2 update failed at keyframe %d: %s", self.keyframe, str(error)[:300])
        self.ledger.failure(self.keyframe_stamps[-1], OPTIMIZER_FAILURE, str(error))
        self.ledger.counts["optimizer_failures"] += 1
        self._roll_back(keyframes)

    def _poisoned(self, measurement: Measurement, error: Exception, keyframes: int) -> None:
        """Processing `measurement` raised: refuse it as poison and roll back."""
        log.error("poison %s at %.3f", kind_of(measurement).name, measurement.stamp, exc_info=error)
        self.ledger.refuse(measurement, Refusal(POISON, f"{type(error).__name__}: {error}"))
        self._roll_back(keyframes)

    def _roll_back(self, keyframes: int) -> None:
        """Back to the first `keyframes` keyframes and the factors accepted with them."""
        del self.keyframe_stamps[keyframes:]
        self.filtered.truncate(keyframes)
        for sensor in self.sensors.values():
            sensor.update_failed()
        self._renumbered(self.graph.rebuild(), {})

    def _renumbered(self, renumbering: np.ndarray, summary: dict[int, int]) -> None:
        for sensor in self.sensors.values():
            sensor.renumbered(renumbering, summary)

    # ------------------------------------------------------------------ results

    @property
    def updates(self) -> int:
        """iSAM2 updates so far: the version of every estimate derived from the graph."""
        return self.graph.updates

    @property
    def map_version(self) -> tuple[int, int, int]:
        """Changes whenever the map may have: an iSAM2 update moves landmarks, a processed frame
        adds observations, tentatives and tracks (none of which needs an update), an AIS report
        moves its station."""
        counts = self.ledger.counts
        return self.graph.updates, counts["features_used"], counts["ais_used"]

    @property
    def local_frame(self) -> LocalFrame | None:
        return self.georeference.local_frame

    @property
    def georeferenced(self) -> bool:
        """Whether the map frame is tied to WGS84 (by GPS, or by a configured datum)."""
        return self.georeference.by_gps

    @property
    def landmarks(self) -> LandmarkBook:
        return self._features.book

    @property
    def ais_targets(self) -> AisTargets:
        return self.sensors[AisReport].targets

    @property
    def associations(self) -> list[tuple[float, int, int]]:
        return self._features.associations

    @property
    def newest_stamp(self) -> float:
        """The newest capture time seen (s since epoch): "now" in sensor time."""
        return self._buffer.watermark

    @property
    def processed_until(self) -> float:
        """The capture time (s since epoch) of the measurement processed last."""
        return self.now

    @property
    def num_keyframes(self) -> int:
        return len(self.keyframe_stamps)

    def keyframe_time(self, index: int) -> float:
        return self.keyframe_stamps[index]

    def pending(self) -> list[Measurement]:
        """The measurements the reorder lag still holds, in capture order."""
        return self._buffer.pending()

    def trajectory(self) -> list[tuple[float, gtsam.Pose3]]:
        """The smoothed trajectory: every keyframe's current (iSAM2) estimate, and for those
        marginalized their last one."""
        if not self.initialized:
            return []
        estimate, stamps = self.graph.smoothed(), self.keyframe_stamps
        poses = self.history.marginalized_poses()
        poses += [estimate.atPose3(X(k)) for k in range(len(poses), len(stamps))]
        return list(zip(stamps, poses, strict=True))

    def filtered_trajectory(self) -> list[tuple[float, gtsam.Pose3]]:
        """Each keyframe as first estimated, using only measurements up to its own stamp."""
        return [(p.stamp, p.pose) for p in self.filtered]

    def factor_graph(self) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """The graph's factors (the summary of marginalized keyframes and everything accepted
        since) and the current estimate, for a batch re-solve."""
        return self.graph.accepted_factors(), self.graph.smoothed()

    def map_layers(self, trajectory: list[tuple[float, gtsam.Pose3]]) -> dict[str, list]:
        """What the sensors serve beside `trajectory` (e.g. depth soundings placed on it)."""
        layers: dict[str, list] = {}
        for sensor in self.sensors.values():
            layers.update(sensor.map_layers(trajectory))
        return layers

    def mapped_landmarks(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Every static landmark's position and marginal covariance (map frame)."""
        return self._features.mapped_landmarks()

    def mapped_changes(self, since: int) -> tuple[int, set[int] | None]:
        """Of the map as `mapped_landmarks` made it last: its refresh count, and the ids made
        again or gone after refresh `since` (None: too long ago, every one may have)."""
        mapped = self._features.mapped
        return mapped.serial, mapped.changed_since(since)

    def motion_state(self) -> MotionState | None:
        """The latest optimized state, carried to the capture time processed last."""
        latest = self.latest()
        if latest is None:
            return None
        last_imu = self.imu.last
        return MotionState(
            latest, self.predicted(), self.bias, self.now, last_imu, self.velocity_covariance.copy()
        )

    def predict(self, stamp: float) -> PoseEstimate | None:
        """Pose at `stamp`, propagated with IMU samples (processed and still buffered) from the
        latest keyframe: the fresh pose an autopilot wants between keyframes."""
        state = self.motion_state()
        if state is None:
            return None
        samples = SampleTimeline(m for m in self._buffer.pending() if isinstance(m, ImuSample))
        return Propagation(self.imu.params, state).predict(samples, stamp)

    def live_detections(self) -> list[LiveDetection]:
        """Each detector's newest frame not yet processed (held by the reorder lag), placed with
        `predict` and associated against the current map without changing it."""
        return self._features.live_detections(self.now, self.predict)

    def status(self) -> dict:
        return {
            "initialized": self.initialized,
            "waiting_for": None if self.initialized else self.startup.waiting,
            "georeferenced": self.georeferenced,
            "keyframes": self.num_keyframes,
            "keyframes_marginalized": self.history.first_kept,
            "factorization": self.graph.factorization.lower(),  # iSAM2's, now
            "qr_refactorizations": self.graph.refactorizations,
            "buffered": len(self._buffer),
            "caught_up": not self._buffer.has_ready(),  # everything released is processed
            "watermark": known(self._buffer.watermark),
            "processed_until": known(self.now),
            **self.ledger.summary(),
            "landmarks": self.landmarks.state_counts(),
        }
