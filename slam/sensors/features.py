"""Detections (docks, buoys, vessels): associated with the map's landmarks, confirmed, tracked
when they move, and bearing-range factors between keyframes and static landmarks (thesis 3.3)."""

from __future__ import annotations

import logging
from collections import deque

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L, X

from slam.config import DetectorConfig, SlamConfig
from slam.frames import pose_part, skew
from slam.hull import planar_factor
from slam.landmarks import (
    AMBIGUOUS,
    MOVING,
    STATIC,
    Landmark,
    LandmarkBook,
    Observation,
    mahalanobis,
)
from slam.mapped import MappedTable
from slam.measurements import Feature, FeatureArray
from slam.merging import duplicate_pairs, same_object_factor
from slam.placement import LiveDetection, WaitingFrames, observe, place_frame
from slam.revisits import MappedPoint, RevisitHold
from slam.sensors.base import Context, Keyframe, Sensor
from slam.validation import (
    BAD_SHAPE,
    NOT_INITIALIZED,
    OUT_OF_BOUNDS,
    UNKNOWN_CLASS,
    UNKNOWN_DETECTOR,
    Refusal,
    check_covariance,
    check_frame,
    check_magnitude,
    check_quaternion,
    check_sigmas,
    check_vector,
    sigmas_within,
    symmetric,
)

log = logging.getLogger(__name__)


def validate(config: SlamConfig, array: FeatureArray) -> None:
    detector = config.detectors.get(array.detector)
    if detector is None:
        raise Refusal(
            UNKNOWN_DETECTOR, f"detector {array.detector!r} is not among {sorted(config.detectors)}"
        )
    check_frame(config, array.frame_id, detector.frame_id)
    if _plainly_valid(detector, array.features):
        return
    for i, feature in enumerate(array.features):
        _validate_feature(detector, f"features[{i}]", feature)


def _plainly_valid(detector: DetectorConfig, features: list[Feature]) -> bool:
    """Whether every feature passes `_validate_feature`, checked for the whole frame at once
    (a 1,000-buoy survey spent 15% of its replay in those checks one feature at a time). Only
    as strict or stricter: False says nothing is wrong yet, only that the feature-by-feature
    checks must run and name what is."""
    if any(f.orientation_xyzw is not None for f in features) or any(
        f.object_class not in detector.classes for f in features
    ):
        return False
    arrays = (
        _stacked([f.position for f in features], (3,)),
        _stacked([f.covariance for f in features], (3, 3)),
        _stacked([f.confidence for f in features], ()),
        _stacked([f.extent for f in features if f.extent is not None], (3,)),
        _stacked([f.velocity for f in features if f.velocity is not None], (3,)),
    )
    if any(a is None or not np.isfinite(a).all() for a in arrays):
        return False
    positions, covariances, confidences, extents, velocities = arrays
    return (
        bool(((confidences >= 0.0) & (confidences <= 1.0)).all())
        and bool(((extents >= 0.0) & (extents <= detector.max_extent)).all())
        and _norms_within(positions, detector.max_range)
        and _norms_within(velocities, detector.max_object_speed)
        and _covariances_plainly_valid(covariances, detector.sigma_bounds)
    )


def _norms_within(vectors: np.ndarray, limit: float) -> bool:
    with np.errstate(over="ignore"):  # an overflow is out of range, as the checks say
        return bool((np.linalg.norm(vectors, axis=1) <= limit * (1 - 1e-12)).all())


def _covariances_plainly_valid(covariances: np.ndarray, bounds) -> bool:
    """`check_covariance` and `check_sigmas` on a stack."""
    if not len(covariances):
        return True
    if not symmetric(covariances):
        return False
    try:
        np.linalg.cholesky(covariances)
    except np.linalg.LinAlgError:
        return False
    return sigmas_within(covariances, bounds)


def _stacked(values: list, shape: tuple) -> np.ndarray | None:
    """`values` as one float array of len(values) x `shape`, or None where any is not."""
    try:
        array = np.array(values, dtype=float)
    except (TypeError, ValueError):
        return None
    return array.reshape((0, *shape)) if not values else array if array.shape[1:] == shape else None


def _validate_feature(detector: DetectorConfig, name: str, feature: Feature) -> None:
    if feature.object_class not in detector.classes:
        raise Refusal(
            UNKNOWN_CLASS,
            f"{name}.class {feature.object_class!r} is not among {detector.classes}",
            f"{name}.class",
        )
    position = check_vector(f"{name}.position", feature.position, 3)
    check_magnitude(f"{name}.position", position, detector.max_range, "m")
    covariance = check_covariance(f"{name}.covariance", feature.covariance, 3)
    check_sigmas(f"{name}.covariance", covariance, detector.sigma_bounds, "m")
    if not 0.0 <= feature.confidence <= 1.0:
        raise Refusal(
            BAD_SHAPE, f"{name}.confidence {feature.confidence} not in [0, 1]", f"{name}.confidence"
        )
    if feature.velocity is not None:
        velocity = check_vector(f"{name}.velocity", feature.velocity, 3)
        check_magnitude(f"{name}.velocity", velocity, detector.max_object_speed, "m/s")
    if feature.extent is not None:
        extent = check_vector(f"{name}.extent", feature.extent, 3)
        if np.any(extent < 0) or np.any(extent > detector.max_extent):
            raise Refusal(
                OUT_OF_BOUNDS,
                f"{name}.extent {extent.tolist()} m outside [0, {detector.max_extent}] per axis",
                f"{name}.extent",
            )
    if feature.orientation_xyzw is not None:
        check_quaternion(f"{name}.orientation_xyzw", feature.orientation_xyzw)


FREE_SIGMA = 1e3  # m: an axis a prior leaves free
# The reach test's gate, in multiples of the association gate: its covariance leaves out the
# pose-landmark correlation, which can make the true offset's covariance smaller or larger.
REACH_MARGIN = 4.0
MAPPED = "mapped"  # the book's watcher for the mapped landmarks
LANDMARK_KEY = np.uint64(ord("l") << 56)  # gtsam.Symbol("l", 0): L(i) is this plus i


def _add_detection_factor(keyframe: Keyframe, landmark: int, observation: Observation, kernel):
    """A 3-D bearing and range from base_link; a planar sensor's in the level plane only."""
    body = observation.body_position
    if observation.height_sigma is not None:
        covariance = observation.body_covariance[:2, :2]
        pose = X(keyframe.index)
        keyframe.add_rebuildable(planar_factor, pose, L(landmark), body[:2], covariance, kernel)
        return
    distance = float(np.linalg.norm(body))
    bearing = gtsam.Unit3(body)
    # Cartesian covariance -> (bearing tangent, range): J = [B^T / r; d^T].
    jacobian = np.vstack([bearing.basis().T / distance, body / distance])
    covariance = jacobian @ observation.body_covariance @ jacobian.T
    noise = gtsam.noiseModel.Robust.Create(kernel, gtsam.noiseModel.Gaussian.Covariance(covariance))
    keyframe.factors.add(
        gtsam.BearingRangeFactor3D(X(keyframe.index), L(landmark), bearing, distance, noise)
    )


def _height_prior(landmark: int, initial: np.ndarray, observation: Observation):
    """Where a planar sensor's new landmark was placed, in height only (x, y left free)."""
    sigmas = np.array([FREE_SIGMA, FREE_SIGMA, observation.height_sigma])
    return gtsam.PriorFactorPoint3(L(landmark), initial, gtsam.noiseModel.Diagonal.Sigmas(sigmas))


class FeatureSensor(Sensor):
    """The landmark book and the graph's side of it (factors, marginals, removals)."""

    makes_keyframes = False  # a frame with landmark factors asks for its own update

    def __init__(self, config: SlamConfig, frames: dict[str, gtsam.Pose3], graph) -> None:
        super().__init__(config, frames, graph)
        self.book = LandmarkBook(config.landmarks)
        landmarks = config.landmarks
        self.revisits = RevisitHold(
            landmarks.revisit_hold, landmarks.revisit_min_sightings, landmarks.gate_probability
        )
        # (stamp, feature index, landmark), the newest of them
        self.associations: deque[tuple[float, int, int]] = deque(
            maxlen=config.estimator.history_kept
        )
        self._pending: list[tuple[Landmark, Observation, bool]] = []
        self._merges: list[tuple[Landmark, Landmark]] = []  # (kept, dropped), for the next keyframe
        self._charts: list[tuple[Landmark, np.ndarray]] = []  # charted priors, for the next one
        self._charting: list[Landmark] = []  # those the update under way carries
        # landmark id -> (update, factor count, marginal): for association, and for queries
        self._marginals: dict[int, tuple[int, int, np.ndarray]] = {}
        self._query_marginals: dict[int, tuple[int, int, np.ndarray]] = {}
        # Set by refresh_all (the end of a recording): queries then take current marginals.
        self._current_marginals = False
        self._slots: list[tuple[int, Landmark, int]] = []
        self.mapped = MappedTable()
        self.book.watch(MAPPED)
        self._touched: set[int] = set()  # landmarks whose marginal changed since `mapped`'s
        self._unbounded: set[int] = set()  # mapped without a fresh marginal: asked every update
        self._relative: tuple[tuple, dict] = ((), {})  # (update, keyframe) -> offsets, by id
        self._map_size: tuple[int, int] = (-1, 0)  # (update, static landmarks)
        self._placed: list[Landmark] = []  # the landmarks that took factors in the last update
        self._last_landmark_keyframe: tuple[float, np.ndarray] | None = None
        self.waiting = WaitingFrames()  # each detector's newest frame still in the buffer

    def queued(self, array: FeatureArray) -> None:
        self.waiting.offer(array)

    # ---------------------------------------------------------------- processing

    def process(self, array: FeatureArray, context: Context) -> None:
        if not context.initialized:
            raise Refusal(NOT_INITIALIZED, "no pose yet to place the detections from")
        context.bring_to(array.stamp)
        pose = context.predicted().pose()
        detector = self.config.detectors[array.detector]
        observations = [
            observe(self.config, self.frames, array, i, pose, context.latest().covariance)
            for i, feature in enumerate(array.features)
            if feature.confidence >= detector.min_confidence
        ]
        matches = self.book.associate(
            observations,
            lambda landmarks, seen: self._relative_estimates(
                self._in_reach(landmarks, seen), seen, context
            ),
        )
        matches = self._decide_held(observations, matches, context)
        allowed = self._factors_allowed(array.stamp, pose)
        for observation, match in zip(observations, matches, strict=True):
            self._take(array, observation, match, allowed, context)
        self.book.expire(array.stamp)
        context.ledger.accept(array, detections=len(observations))
        self._keep_most_informative(context)
        if self._pending:
            self._last_landmark_keyframe = (array.stamp, pose.translation())
            context.add_update(array.stamp)

    def _decide_held(self, observations: list[Observation], matches: list, context) -> list:
        """The frame's ambiguous sightings, and its loose revisits (`_loose`), go to the revisit
        hold with the static landmarks each may be; those a jointly compatible hypothesis pairs
        take their landmark, the rest are used for nothing."""
        if self.revisits.window <= 0:
            return matches
        matches = list(matches)
        loose = [i for i, match in enumerate(matches) if self._loose(observations[i], match)]
        held = [i for i, match in enumerate(matches) if match == AMBIGUOUS or i in loose]
        if not held:
            return matches
        for i in loose:
            matches[i] = AMBIGUOUS
        taken = {match for match in matches if match not in (None, AMBIGUOUS)}
        statics = [lm for lm in self.book.nearby(observations) if lm.state == STATIC]
        points = {lm.id: self._mapped_point(lm) for lm in statics}
        frame = [
            (observations[i], self._within_reach(observations[i], points, taken)) for i in held
        ]
        decided = self.revisits.decide(frame, points)
        counts = context.ledger.counts
        counts["revisits_deferred"] += len(loose)
        counts["detections_matched_jointly"] += len(decided)
        counts["revisit_searches_cut"] += int(self.revisits.cut)
        for k, landmark_id in decided.items():
            matches[held[k]] = landmark_id
        return matches

    def _loose(self, observation: Observation, match) -> bool:
        """A static landmark unseen for `revisit_after`, matched through an offset known far
        worse than the sighting itself (`revisit_pose_ratio`, largest horizontal variance to
        largest): the vessel's drift since, not the sighting, made it fit, and a neighbour of
        the true object fits as well. One such match drags map and pose onto it; it is taken
        only with others that agree (the hold)."""
        if match in (None, AMBIGUOUS):
            return False
        landmark = self.book.landmarks[match]
        if landmark.state != STATIC:
            return False
        if observation.stamp - landmark.last_seen < self.config.landmarks.revisit_after:
            return False
        estimate = self._relative[1].get(match)
        if estimate is None:
            return False
        offset = np.linalg.eigvalsh(estimate[1][:2, :2])[-1]
        own = np.linalg.eigvalsh(observation.sensor_covariance[:2, :2])[-1]
        return offset > self.config.landmarks.revisit_pose_ratio * own

    def _mapped_point(self, landmark: Landmark) -> MappedPoint:
        mean, covariance = self._bounding_estimate(landmark)
        return MappedPoint(np.asarray(mean)[:2], covariance[:2, :2])

    def _within_reach(self, observation: Observation, points: dict, taken: set) -> tuple:
        """The static landmarks this sighting may be, by its absolute covariance (the pose's
        whole uncertainty counted) at the level that made it ambiguous."""
        ids = [landmark_id for landmark_id in points if landmark_id not in taken]
        if not ids:
            return ()
        offsets = observation.position[:2] - np.array([points[i].position for i in ids])
        covariances = observation.covariance[:2, :2] + np.array([points[i].covariance for i in ids])
        near = mahalanobis(offsets, covariances) <= self.book.exclusion_2d
        return tuple(i for i, keep in zip(ids, near, strict=True) if keep)

    def _take(self, array, observation, match, allowed: bool, context: Context) -> None:
        movable = observation.object_class in self.config.detectors[array.detector].movable_classes
        if match == AMBIGUOUS:
            context.ledger.counts["detections_ambiguous"] += 1
            self.associations.append((array.stamp, observation.index, AMBIGUOUS))
            return
        if match is None:
            landmark = self.book.new_landmark(observation)
        else:
            landmark = self.book.landmarks[match]
            self._note_revisit(landmark, observation, context)
            self.book.record(landmark, observation)
        self.associations.append((array.stamp, observation.index, landmark.id))
        self._advance(landmark, observation, movable, allowed, context)

    def _note_revisit(self, landmark: Landmark, observation: Observation, context) -> None:
        """A static landmark seen again after `revisit_after`: the sighting's NIS per degree of
        freedom, averaged into status (health). About 1 when the odometry's and the detectors'
        covariances are honest; well above it, the drift between visits is larger than the
        odometry says, and loops will fail to close (the gate refuses the old landmarks and
        maps them again beside themselves)."""
        if landmark.state != STATIC:
            return
        if observation.stamp - landmark.last_seen < self.config.landmarks.revisit_after:
            return
        estimate = self._relative[1].get(landmark.id)
        if estimate is None:
            return
        mean, covariance = estimate
        axes = [0, 1] if observation.height_sigma is not None else [0, 1, 2]
        offset = (observation.position - mean)[axes]
        try:
            nis = mahalanobis(
                offset, (covariance + observation.sensor_covariance)[np.ix_(axes, axes)]
            )
        except np.linalg.LinAlgError:
            return
        health = context.ledger.health
        count = health.get("landmark_revisits", 0) + 1
        health["landmark_revisits"] = count
        average = health.get("landmark_revisit_nis_per_dof", 0.0)
        health["landmark_revisit_nis_per_dof"] = float(
            average + (nis / len(axes) - average) / count
        )

    def _advance(self, landmark, observation, movable: bool, allowed: bool, context) -> None:
        """What one more observation does to a tentative, static or moving object."""
        book, config = self.book, self.config.landmarks
        if landmark.state == MOVING:
            book.update_track(landmark, observation)
            landmark.keyframes.append(context.keyframe)  # an odometry-moving edge of the graph
        elif landmark.state == STATIC:
            if book.motion_confirmed(landmark, movable):
                self._make_moving(landmark, context)
            elif allowed:
                self._pending.append((landmark, observation, False))
        elif book.recent_observations(landmark, observation.stamp) >= config.confirm_observations:
            span = observation.stamp - landmark.first_seen
            if book.is_moving(landmark, movable):
                book.start_track(landmark)
            elif not movable or span >= config.movable_confirm_time:
                # Confirmed: only now does the object touch the graph.
                book.set_state(landmark, STATIC)
                self._pending.append((landmark, observation, True))

    def _keep_most_informative(self, context: Context) -> None:
        """At most `max_factors_per_keyframe` re-observations per keyframe, the most precise
        ones: every landmark factor links a keyframe to an old variable, and many of them make
        the Bayes tree dense and each update slow. New landmarks always get their first factor."""
        limit = self.config.landmarks.max_factors_per_keyframe
        new = [entry for entry in self._pending if entry[2]]
        again = [entry for entry in self._pending if not entry[2]]
        if len(again) <= limit:
            return
        again.sort(key=lambda entry: np.linalg.det(entry[1].body_covariance))
        context.ledger.counts["landmark_factors_skipped"] += len(again) - limit
        self._pending = new + again[:limit]

    def _factors_allowed(self, stamp: float, pose: gtsam.Pose3) -> bool:
        """Thesis "minimum feature distance" as a rate limit on landmark keyframes."""
        last = self._last_landmark_keyframe
        if last is None:
            return True
        config = self.config.landmarks
        travelled = float(np.linalg.norm(pose.translation() - last[1]))
        return travelled >= config.min_travel or stamp - last[0] >= config.max_interval

    def _make_moving(self, landmark: Landmark, context: Context) -> None:
        """A mapped object turned out to move: its factors leave iSAM2 and it becomes a track."""
        key = L(landmark.id)
        mean, _ = self._static_estimate(landmark)
        # A weak prior keeps the now factor-less variable determined; it constrains nothing else.
        prior = gtsam.NonlinearFactorGraph()
        prior.add(gtsam.PriorFactorPoint3(key, mean, gtsam.noiseModel.Isotropic.Sigma(3, 1e3)))
        self.graph.remove(landmark.factor_indices, prior)
        context.ledger.counts["landmark_factors_removed"] += len(landmark.factor_indices)
        landmark.factor_indices = []
        self.book.start_track(landmark)
        log.info(
            "landmark %d (%s) is moving: factors removed, now a track",
            landmark.id,
            landmark.object_class,
        )

    # ---------------------------------------------------------------- factors

    def keyframe_done(self, stamp: float, bias: gtsam.imuBias.ConstantBias) -> None:
        self._take_fresh_marginals()
        config = self.config.landmarks
        if self.graph.updates % config.merge_interval == 0:
            self._merges = duplicate_pairs(
                self.graph,
                self.book.live(STATIC),
                config.merge_radius,
                config.merge_probability,
                config.merge_max_sigma,
            )

    def _merge_duplicates(self, keyframe: Keyframe, context: Context) -> None:
        """Each queued pair tied by a zero-offset factor; the factors of the dropped entry
        count as the kept one's (if it turns out to move, they all leave the graph)."""
        for kept, dropped in self._merges:
            if dropped.id not in self.book.landmarks or kept.id not in self.book.landmarks:
                continue
            self._slots.append((keyframe.factors.size(), kept, keyframe.index))
            keyframe.factors.add(same_object_factor(kept, dropped))
            kept.factor_indices.extend(dropped.factor_indices)
            self._marginals.pop(dropped.id, None)
            self.book.merge(kept, dropped)
            context.ledger.counts["landmarks_merged"] += 1
            log.info("landmark %d merged into %d: one object", dropped.id, kept.id)
        self._merges = []

    def chart(self, landmark: Landmark, mmsi: int, position: np.ndarray) -> None:
        """An aid to navigation's charted position for `landmark`: a prior at the next update."""
        self.book.set_charted(landmark, mmsi)
        self._charts.append((landmark, np.array(position)))

    def _add_charts(self, keyframe: Keyframe, context: Context) -> None:
        """Each charted position a horizontal prior on its landmark (its height left free),
        robust: one wrong match must not drag the map."""
        sigma = self.config.ais.aid_position_sigma
        noise = gtsam.noiseModel.Robust.Create(
            gtsam.noiseModel.mEstimator.Huber.Create(self.config.landmarks.robust_kernel_width),
            gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma, sigma, FREE_SIGMA])),
        )
        for landmark, position in self._charts:
            if landmark.id not in self.book.landmarks or landmark.state != STATIC:
                continue
            self._charting.append(landmark)
            self._slots.append((keyframe.factors.size(), landmark, keyframe.index))
            keyframe.factors.add(gtsam.PriorFactorPoint3(L(landmark.id), position, noise))
            context.ledger.counts["landmarks_charted"] += 1
            log.info("landmark %d is aid to navigation %d: its charted position", landmark.id,
                     landmark.charted)  # fmt: skip
        self._charts = []

    def keyframe_factors(self, keyframe: Keyframe, context: Context) -> None:
        self._merge_duplicates(keyframe, context)
        self._add_charts(keyframe, context)
        kernel = gtsam.noiseModel.mEstimator.Huber.Create(self.config.landmarks.robust_kernel_width)
        for landmark, observation, new in self._pending:
            position = keyframe.factors.size()
            _add_detection_factor(keyframe, landmark.id, observation, kernel)
            self._slots.append((position, landmark, keyframe.index))
            if new:
                initial, _ = landmark.tentative_estimate()
                keyframe.values.insert(L(landmark.id), initial)
                if observation.height_sigma is not None:  # nothing measures its height
                    keyframe.factors.add(_height_prior(landmark.id, initial, observation))
        self._pending = []

    def factors_placed(self, result: gtsam.ISAM2Result, offset: int) -> None:
        """The update took this keyframe's factors: where its landmark factors went."""
        indices = result.getNewFactorsIndices()
        for position, landmark, j in self._slots:
            landmark.factor_indices.append(int(indices[position]))
            landmark.keyframes.append(j)
        self._placed = list({lm.id: lm for _, lm, _ in self._slots}.values())
        self._slots, self._charting = [], []

    def _take_fresh_marginals(self) -> None:
        """The marginal of each landmark that took a factor in this update. Just after it the
        landmark sits at the top of the Bayes tree, where a marginal costs about half a
        millisecond (a 1,000-buoy field: 0.5 ms p50, 1.2 ms p99 for the update's six or so);
        later, below a large map's dense separators, up to a second. As information only grows
        it stays an upper bound of the landmark's marginal until its next factor."""
        updates = self.graph.updates
        for landmark in self._placed:
            if landmark.state == STATIC and landmark.id in self.book.landmarks:
                marginal = self.graph.marginal_covariance(L(landmark.id))
                self._keep_marginal(landmark, marginal, updates)
        self._placed = []

    def _keep_marginal(self, landmark: Landmark, marginal: np.ndarray, updates: int) -> None:
        """The association's marginal of `landmark`, as of `updates` and its factors now."""
        self._marginals[landmark.id] = (updates, len(landmark.factor_indices), marginal)
        self._touched.add(landmark.id)

    def update_failed(self) -> None:
        self._slots, self._placed = [], []
        for landmark in self._charting:  # its prior went with the update: matched again later
            self.book.set_charted(landmark, None)
        self._charting = []

    def renumbered(self, renumbering: np.ndarray, summary: dict[int, int]) -> None:
        """The graph restarted: each landmark's factors where they are now (the marginalized
        ones gone, the summary's prior on it in their place)."""
        for landmark in self.book.landmarks.values():
            before = len(landmark.factor_indices)
            indices = [int(renumbering[i]) for i in landmark.factor_indices]
            landmark.factor_indices = [i for i in indices if i >= 0]
            if L(landmark.id) in summary:
                landmark.factor_indices.append(summary[L(landmark.id)])
            self._renumber_marginal(landmark, before)
        # The association's marginals stay: each landmark's summary keeps its marginal, and a
        # large map's would cost up to a second each to take again.
        self._query_marginals.clear()
        self.mapped.stale = True

    def _renumber_marginal(self, landmark: Landmark, factors_before: int) -> None:
        """A marginal taken after the landmark's newest factor stays that: marginalizing the
        poses that saw it moves their information into the summary, not out of the landmark.
        Counted against its factors as they are now, it stays fresh (on a 1,000-buoy survey
        every marginalization otherwise left the next map query to take each landmark's
        marginal again, up to a second each: snapshots 222 s over 120 s of mission)."""
        kept = self._marginals.get(landmark.id)
        if kept is not None and kept[1] == factors_before:
            self._marginals[landmark.id] = (kept[0], len(landmark.factor_indices), kept[2])

    # ---------------------------------------------------------------- the map

    def mapped_landmarks(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Every static landmark's position and covariance (map frame): its marginal as taken
        just after its newest factor, an upper bound of the current one (information only
        grows), or after `refresh_all` the current marginal. Refreshing queries' marginals as
        the graph grew cost the daemon's estimator process 6 ms a frame on a 29-buoy harbor
        (a marginal 23 ms, deep in a 600 s window's Bayes tree), for covariances that had
        shrunk by what other landmarks' sightings told the poses. Made again after an update
        only where it can have changed (`slam.mapped`)."""
        # Every map, obstacle and graph query asks; the answer changes only with an update.
        mapped, updates = self.mapped, self.graph.updates
        if mapped.version == updates and not mapped.stale:
            return mapped.entries
        touched = self.book.take_changed(MAPPED) | self._touched | self._unbounded
        self._touched = set()
        if mapped.stale:
            self._unbounded = set()
            static = [lm.id for lm in self.book.live(STATIC)]
            mapped.remake(self._mapped_entries(static), updates, self._deltas)
        else:
            mapped.refresh(updates, touched, self._is_mapped, self._mapped_entries, self._deltas)
        self._unbounded.intersection_update(mapped.entries)
        return mapped.entries

    def _is_mapped(self, landmark_id: int) -> bool:
        landmark = self.book.landmarks.get(landmark_id)
        return landmark is not None and landmark.state == STATIC

    def _mapped_entries(self, ids: list[int]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        return {i: self._query_estimate(self.book.landmarks[i]) for i in ids}

    def _deltas(self, ids: list[int]) -> np.ndarray:
        """iSAM2's delta of each landmark in `ids`, one row each (a landmark's estimate is its
        linearization point plus this: where neither changed, nor did the estimate)."""
        keys = (LANDMARK_KEY + np.array(ids, dtype=np.uint64)).tolist()
        return self.graph.isam.getDelta().vector(keys).reshape(-1, 3)

    def _query_estimate(self, landmark: Landmark) -> tuple[np.ndarray, np.ndarray]:
        fresh = None if self._current_marginals else self._fresh_marginal(landmark)
        if fresh is not None:
            self._unbounded.discard(landmark.id)
            return self.graph.isam.calculateEstimatePoint3(L(landmark.id)), fresh
        self._unbounded.add(landmark.id)  # its marginal refreshes by age: asked every update
        return self._static_estimate(landmark, self._query_marginals)

    def _fresh_marginal(self, landmark: Landmark) -> np.ndarray | None:
        """The marginal taken just after the landmark's newest factor (`_take_fresh_marginals`),
        if it has taken none since."""
        fresh = self._marginals.get(landmark.id)
        if fresh is None or fresh[1] != len(landmark.factor_indices):
            return None
        return fresh[2]

    def refresh_all(self) -> None:
        """The final map with every marginal current (end of a recording): queries take
        current marginals from now on."""
        self._query_marginals.clear()
        self.mapped.stale = True
        self._current_marginals = True

    def _static_estimate(
        self, landmark: Landmark, cache: dict | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Current position and marginal covariance of a mapped landmark. A marginal costs about
        a millisecond, so it is recomputed when the landmark has new factors or about every
        `marginal_refresh` updates; in between it can only over-state the uncertainty slightly
        (other landmarks' observations shrink it through the poses).

        Association uses its own cache, queries theirs (`cache`): the moment a query arrives
        must not change what the estimator decides, or a live run would differ from its replay.
        """
        updates, key = self.graph.updates, L(landmark.id)
        factors = len(landmark.factor_indices)
        fresh = self._fresh_marginal(landmark) if self._large_map() else None
        if fresh is not None:  # a refresh now could take a second
            return self.graph.isam.calculateEstimatePoint3(key), fresh
        cache = self._marginals if cache is None else cache
        cached = cache.get(landmark.id)
        refresh = self.config.landmarks.marginal_refresh
        age = 0 if cached is None else updates - cached[0]
        # Each landmark refreshes at its own phase of the cycle, so that one query does not pay
        # for them all at once (they were cached together); at twice the period regardless.
        due = (age >= refresh and (updates + landmark.id) % refresh == 0) or age >= 2 * refresh
        if cached is None or cached[1] != factors or due:
            cached = (updates, factors, self.graph.marginal_covariance(key))
            cache[landmark.id] = cached
            self._touched.add(landmark.id)
        # After the marginal: it may have refactored iSAM2 (slam.graph).
        return self.graph.isam.calculateEstimatePoint3(key), cached[2]

    def _in_reach(self, landmarks: list[Landmark], observations: list[Observation]) -> list:
        """The landmarks some observation could be, by the cheap conservative test (cached
        marginals, the pose's uncertainty counted on both sides) with a wide margin: only
        these are worth a joint marginal."""
        if not landmarks:
            return []
        bounds = [self._bounding_estimate(landmark) for landmark in landmarks]
        means = np.array([mean for mean, _ in bounds])
        covariances = np.array([covariance for _, covariance in bounds])
        positions = np.array([o.position for o in observations])
        observed = np.array([o.covariance for o in observations])
        offsets = positions[None, :, :] - means[:, None, :]
        distance = mahalanobis(offsets, covariances[:, None] + observed[None])
        near = (distance <= REACH_MARGIN * self.book.gate).any(axis=1)
        return [landmark for landmark, keep in zip(landmarks, near, strict=True) if keep]

    def _bounding_estimate(self, landmark: Landmark) -> tuple[np.ndarray, np.ndarray]:
        """The landmark's position and a covariance no smaller than its marginal: the cached
        one however old (information only grows; a summary keeps its marginal). A landmark
        seen long ago sits deep in the Bayes tree, where a fresh marginal costs tens of ms."""
        cached = self._marginals.get(landmark.id)
        if cached is None:
            return self._static_estimate(landmark)
        return self.graph.isam.calculateEstimatePoint3(L(landmark.id)), cached[2]

    def _relative_estimates(self, landmarks: list[Landmark], observations, context) -> dict:
        """Each landmark's position and the covariance of its offset from the vessel: from the
        joint marginal of the newest keyframe and the landmarks, so the pose's uncertainty they
        share cancels; on a large map, for the landmarks `_conservative` allows, the landmark's
        marginal plus the pose's part at it instead. Frames come faster than updates, and until
        the next update the answer is the same: kept per (update, keyframe), the new
        candidates' computed in one call."""
        version = (self.graph.updates, context.keyframe)
        if self._relative[0] != version:
            self._relative = (version, {})
        known = self._relative[1]
        missing = [lm for lm in landmarks if lm.id not in known]
        if missing:
            conservative = self._conservative(missing, observations, context.latest())
            joint = [lm for lm in missing if lm.id not in conservative]
            known.update(conservative)
            if joint:
                known.update(self._joint_offsets(joint, context.keyframe))
            counts = context.ledger.counts
            counts["landmark_offsets_conservative"] += len(conservative)
            counts["landmark_offsets_joint"] += len(joint)
        return {lm.id: known[lm.id] for lm in landmarks}

    def _large_map(self) -> bool:
        updates = self.graph.updates
        if self._map_size[0] != updates:
            self._map_size = (updates, len(self.book.ids_in(STATIC)))
        return self._map_size[1] > self.config.landmarks.joint_marginal_max_landmarks

    def _conservative(self, landmarks: list[Landmark], observations, latest) -> dict:
        """Kaess and Dellaert's conservative estimate (2009), where it is safe and needed: the
        landmark's marginal from when it last took a factor (`_take_fresh_marginals`), plus the
        pose's part at it, their correlation dropped. Needed on a map of more than
        `joint_marginal_max_landmarks`: a landmark not seen for a while sits deep in the Bayes
        tree, and a joint marginal with it walks every clique between, each dense with the
        landmarks seen around it (a 1,000-buoy field at 250 s: one second a call). Safe where
        the pose's part is within `conservative_pose_ratio` of the nearest detection's own
        covariance (largest eigenvalue to smallest): a landmark mapped from the vessel's poses
        is positively correlated with it, so dropping the correlation over-states the offset's
        uncertainty, by at most that part twice over. A drifting vessel's part is far larger
        and keeps the joint, however slow."""
        config = self.config.landmarks
        if not self._large_map():
            return {}
        positions = np.array([o.position for o in observations])
        out = {}
        for landmark in landmarks:
            if landmark.id not in self._marginals:
                continue
            mean, marginal = self._bounding_estimate(landmark)
            part = pose_part(mean - latest.position, latest.covariance)
            nearest = observations[int(np.argmin(np.linalg.norm(positions - mean, axis=1)))]
            finest = np.linalg.eigvalsh(nearest.sensor_covariance)[0]
            if np.linalg.eigvalsh(part)[-1] <= config.conservative_pose_ratio * finest:
                out[landmark.id] = (mean, marginal + part)
        return out

    def _joint_offsets(self, landmarks: list[Landmark], keyframe: int) -> dict:
        """r = l - (t + R b), with b the landmark in the keyframe's body frame and Pose3's
        tangent (rotation, translation) in that frame: dr/d(rotation) = R [b]x,
        dr/d(translation) = -R, dr/dl = I."""
        isam, pose_key = self.graph.isam, X(keyframe)
        keys = [pose_key, *(L(lm.id) for lm in landmarks)]
        joint = self.graph.joint_marginal(keys)
        pose = isam.calculateEstimatePose3(pose_key)
        rotation, origin = pose.rotation().matrix(), pose.translation()
        pose_covariance = joint.at(pose_key, pose_key)
        out = {}
        for landmark, key in zip(landmarks, keys[1:], strict=True):
            mean = isam.calculateEstimatePoint3(key)
            jacobian = np.hstack([rotation @ skew(rotation.T @ (mean - origin)), -rotation])
            cross = jacobian @ joint.at(pose_key, key)
            covariance = jacobian @ pose_covariance @ jacobian.T + cross + cross.T
            marginal = joint.at(key, key)
            # The joint holds each landmark's fresh marginal: the bound for reach tests.
            self._keep_marginal(landmark, marginal, self.graph.updates)
            covariance = covariance + marginal
            out[landmark.id] = (mean, 0.5 * (covariance + covariance.T))
        return out

    def live_detections(self, now: float, predict) -> list[LiveDetection]:
        """Each detector's newest frame captured after `now`, placed with `predict(stamp)` (the
        propagated pose) and associated against the map without changing it. The graph takes
        the frame in `lag` seconds later; until then this is how the map shows it."""

        def place(array: FeatureArray) -> list[LiveDetection]:
            estimate = predict(array.stamp)
            if estimate is None:
                return []
            mapped = self.mapped_landmarks()
            return place_frame(self.config, self.frames, self.book, mapped, estimate, array)

        return self.waiting.live(now, place)
