"""Placing the vessel and its detections without changing the map. No I/O.

The fresh pose between keyframes (IMU propagation from the latest optimized state) and a
detection frame's place on the map (its observations associated against the current landmarks)
are the same computation in the estimator and in a process that serves the estimator's results
while it works (`slam.live`): both call these functions.
"""

from __future__ import annotations

import bisect
from collections.abc import Iterable
from dataclasses import dataclass

import gtsam
import numpy as np

from slam.config import SlamConfig
from slam.frames import pose_part
from slam.landmarks import AMBIGUOUS, LandmarkBook, Observation
from slam.measurements import FeatureArray, ImuSample


@dataclass(frozen=True)
class PoseEstimate:
    """State of base_link in the map frame at `stamp` (s since epoch).

    covariance: 6x6 in order (x y z rx ry rz), position in map axes, rotation about map axes.
    """

    stamp: float
    pose: gtsam.Pose3
    velocity: np.ndarray
    covariance: np.ndarray
    keyframe: int

    @property
    def position(self) -> np.ndarray:
        return self.pose.translation()

    @property
    def yaw(self) -> float:
        return float(self.pose.rotation().yaw())


@dataclass(frozen=True)
class LiveDetection:
    """A detection of a frame still waiting in the reorder buffer, placed with the IMU-propagated
    pose of its capture time: what an autopilot needs before the graph takes the frame in.

    landmark: the mapped (or tentative) landmark it would associate to now; None for an object
    not on the map, or when `ambiguous` (too close to a mapped object to call it new).
    """

    detector: str
    stamp: float  # capture time, s since epoch
    index: int  # position in its feature array
    object_class: str
    position: np.ndarray  # map, m
    covariance: np.ndarray  # map, m^2 (detection and propagated pose)
    landmark: int | None
    ambiguous: bool


@dataclass(frozen=True)
class MotionState:
    """The latest optimized state and what propagating it needs (picklable).

    nav: the state carried to `now` (s since epoch), the capture time processed last;
    last_imu: the IMU sample in effect at `now`; velocity_covariance: 3x3, (m/s)^2.
    """

    latest: PoseEstimate
    nav: gtsam.NavState
    bias: gtsam.imuBias.ConstantBias
    now: float
    last_imu: ImuSample | None
    velocity_covariance: np.ndarray


class WaitingFrames:
    """Each detector's newest frame not yet processed, and its placement once asked for (a
    frame is placed once: later asks reuse it until the frame is processed)."""

    def __init__(self) -> None:
        self._newest: dict[str, FeatureArray] = {}
        self._placed: dict[str, tuple[float, list[LiveDetection]]] = {}

    def offer(self, array: FeatureArray) -> None:
        waiting = self._newest.get(array.detector)
        if waiting is None or array.stamp >= waiting.stamp:
            self._newest[array.detector] = array

    def version(self, processed_until: float) -> tuple:
        """The frames that `live` would place now: (detector, stamp) of each."""
        return tuple(
            sorted((d, a.stamp) for d, a in self._newest.items() if a.stamp > processed_until)
        )

    def live(self, processed_until: float, place) -> list[LiveDetection]:
        """The placed detections of the frames captured after `processed_until`; `place(array)`
        places one."""
        live = []
        for detector, array in list(self._newest.items()):
            if array.stamp <= processed_until:
                del self._newest[detector]
                self._placed.pop(detector, None)
                continue
            placed = self._placed.get(detector)
            if placed is None or placed[0] != array.stamp:
                placed = (array.stamp, place(array))
                self._placed[detector] = placed
            live.extend(placed[1])
        return live


class SampleTimeline:
    """IMU samples in capture order, their stamps beside them: the samples between two times
    are found by bisection. A live map whose estimator falls behind holds thousands; a scan of
    them all for every pose asked for made each ask dearer the further it fell behind, until
    the daemon's own process took the core its estimator needed to catch up."""

    def __init__(self, samples: Iterable[ImuSample] = ()) -> None:
        self._samples: list[ImuSample] = []
        self._stamps: list[float] = []
        self._first = 0  # the ones before it are dropped (compacted now and then)
        for sample in samples:
            self.insert(sample)

    def insert(self, sample: ImuSample) -> None:
        """In its place by capture time, after any of the same stamp (a late one too)."""
        if not self._stamps or sample.stamp >= self._stamps[-1]:
            self._stamps.append(sample.stamp)
            self._samples.append(sample)
            return
        index = bisect.bisect_right(self._stamps, sample.stamp, lo=self._first)
        self._stamps.insert(index, sample.stamp)
        self._samples.insert(index, sample)

    def between(self, since: float, until: float) -> list[ImuSample]:
        """The samples captured from `since` to `until`, both included."""
        low = bisect.bisect_left(self._stamps, since, lo=self._first)
        high = bisect.bisect_right(self._stamps, until, lo=low)
        return self._samples[low:high]

    def drop_passed(self, now: float) -> None:
        """Drop the samples a state at `now` has moved past; the one in effect at `now` stays."""
        in_effect = bisect.bisect_right(self._stamps, now, lo=self._first) - 1
        self._first = max(self._first, in_effect)
        if self._first > 1024 and self._first * 2 > len(self._stamps):
            del self._stamps[: self._first], self._samples[: self._first]
            self._first = 0


def _integrate(params, bias, held: ImuSample, since: float, samples, until: float):
    """Preintegration from `since` to `until`: `held` in effect first, then each of `samples`
    (captured in between, in order) until the next. Returns it and the sample in effect at
    `until`."""
    pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
    cursor = since
    for sample in samples:
        if sample.stamp > cursor:
            pim.integrateMeasurement(held.accel, held.gyro, sample.stamp - cursor)
            cursor = sample.stamp
        held = sample
    if until > cursor:
        pim.integrateMeasurement(held.accel, held.gyro, until - cursor)
    return pim, held


def _estimate(state: MotionState, nav: gtsam.NavState, stamp: float) -> PoseEstimate:
    dt = stamp - state.latest.stamp
    grown = state.latest.covariance.copy()
    grown[:3, :3] += state.velocity_covariance * dt * dt
    return PoseEstimate(stamp, nav.pose(), nav.velocity(), grown, state.latest.keyframe)


class Propagation:
    """The one propagation of a `MotionState` past its `now` with IMU samples (each held until
    the next): the pose at a later stamp, its position covariance grown with the velocity's;
    the latest estimate itself without IMU or for a past stamp.

    Given `newest` (the newest capture time), it serves a stream of requests without integrating
    the same samples again for each: the state is carried once to a checkpoint that follows the
    samples at least `hold` seconds behind the newest (requests come for recent stamps), and a
    request integrates only from there. Samples must come in capture order after the
    checkpoint; `reset` otherwise.
    """

    def __init__(self, params, state: MotionState, hold: float = 0.25) -> None:
        self.params, self.state, self.hold = params, state, hold
        self.reset()

    def reset(self) -> None:
        self.nav, self.cursor, self.held = self.state.nav, self.state.now, self.state.last_imu

    def carry_on(self, state: MotionState) -> bool:
        """Take `state` in place of this one's when it is the same estimate carried further (no
        update in between: the estimator only processed more samples), keeping the checkpoint
        ahead of it; False (nothing changed) for another estimate. The estimator reports many
        times between updates, and its `now` runs its reorder lag behind the newest sample:
        starting afresh from each report integrated that lag's samples again every time."""
        old = self.state
        if state.now < old.now or not _same_estimate(old, state):
            return False
        self.state = state
        if self.cursor < state.now:
            self.reset()
        return True

    def predict(
        self, samples: SampleTimeline, stamp: float, newest: float | None = None
    ) -> PoseEstimate:
        state = self.state
        if state.last_imu is None or stamp <= state.now:
            return state.latest
        if stamp < self.cursor:  # earlier than the checkpoint: from the state itself
            return self._from(state.nav, state.now, state.last_imu, samples, stamp)
        if newest is not None:
            self._advance(samples, min(stamp, newest - self.hold))
        return self._from(self.nav, self.cursor, self.held, samples, stamp)

    def _advance(self, samples: SampleTimeline, checkpoint: float) -> None:
        passed = samples.between(self.cursor, checkpoint)
        if passed:
            pim, held = _integrate(
                self.params, self.state.bias, self.held, self.cursor, passed, passed[-1].stamp
            )
            self.nav = pim.predict(self.nav, self.state.bias)
            self.cursor, self.held = passed[-1].stamp, held

    def _from(self, nav, since: float, held: ImuSample, samples, stamp: float) -> PoseEstimate:
        rest = samples.between(since, stamp)
        pim, _ = _integrate(self.params, self.state.bias, held, since, rest, stamp)
        return _estimate(self.state, pim.predict(nav, self.state.bias), stamp)


def _same_estimate(a: MotionState, b: MotionState) -> bool:
    return (
        a.latest.stamp == b.latest.stamp
        and a.latest.pose.equals(b.latest.pose, 0.0)
        and np.array_equal(a.latest.velocity, b.latest.velocity)
        and np.array_equal(a.latest.covariance, b.latest.covariance)
        and np.array_equal(a.bias.vector(), b.bias.vector())
        and np.array_equal(a.velocity_covariance, b.velocity_covariance)
    )


def observe(
    config: SlamConfig,
    frames: dict[str, gtsam.Pose3],
    array: FeatureArray,
    index: int,
    pose: gtsam.Pose3,
    pose_covariance: np.ndarray,
) -> Observation:
    """A detection in base_link and in map, with its covariance (detection + pose)."""
    feature = array.features[index]
    detector = config.detectors[array.detector]
    mount = frames[array.frame_id]
    sensor_covariance = np.asarray(feature.covariance) + np.eye(3) * detector.noise_floor_sigma**2
    if array.planar:
        sensor_covariance[2, 2] += detector.planar_height_sigma**2  # height unseen
    mount_rotation = mount.rotation().matrix()
    body = mount.transformFrom(np.asarray(feature.position, dtype=float))
    body_covariance = mount_rotation @ sensor_covariance @ mount_rotation.T
    rotation = pose.rotation().matrix()
    world = pose.transformFrom(body)
    sensor_map = rotation @ body_covariance @ rotation.T
    covariance = sensor_map + pose_part(rotation @ body, pose_covariance)
    return Observation(
        array.stamp,
        world,
        covariance,
        sensor_map,
        body,
        body_covariance,
        feature.object_class,
        feature.track_id,
        index,
        None if feature.extent is None else np.asarray(feature.extent, dtype=float),
        detector.planar_height_sigma if array.planar else None,
        array.detector,
        feature.confidence,
        pose.translation(),
        pose_covariance,
    )


def place_frame(
    config: SlamConfig,
    frames: dict[str, gtsam.Pose3],
    book: LandmarkBook,
    mapped: dict[int, tuple[np.ndarray, np.ndarray]],
    estimate: PoseEstimate,
    array: FeatureArray,
) -> list[LiveDetection]:
    """A frame's detections placed from `estimate` and associated against `book` (static
    landmarks at their `mapped` position and marginal), the map left unchanged."""
    minimum = config.detectors[array.detector].min_confidence
    observations = [
        observe(config, frames, array, i, estimate.pose, estimate.covariance)
        for i, feature in enumerate(array.features)
        if feature.confidence >= minimum
    ]

    def static_estimates(landmarks, _observations) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        # Marginals only (no joint with this propagated pose): conservative, it ignores their
        # correlation; this placement is what the map shows until the graph takes the frame.
        out = {}
        for landmark in landmarks:
            mean, covariance = mapped[landmark.id]
            lever = mean - estimate.position
            out[landmark.id] = (mean, covariance + pose_part(lever, estimate.covariance))
        return out

    matches = book.associate(observations, static_estimates)
    return [
        LiveDetection(
            array.detector,
            array.stamp,
            observation.index,
            observation.object_class,
            observation.position,
            observation.covariance,
            None if match in (None, AMBIGUOUS) else match,
            match == AMBIGUOUS,
        )
        for observation, match in zip(observations, matches, strict=True)
    ]
