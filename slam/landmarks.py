"""Landmarks: data association, tentatives, static or moving, constant-velocity tracks.

No I/O and no graph here: the estimator asks `associate` what each detection is, and owns the
iSAM2 side (factors, marginals, removal). Positions are in the map frame (ENU), covariances 3x3.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.stats import chi2

from slam.config import DOCK_CLASSES, LandmarkConfig
from slam.frames import pose_part, pose_part_each, skews

STATIC, MOVING, TENTATIVE = "static", "moving", "tentative"
AMBIGUOUS = -1  # association result: an outlier of a mapped object, used for nothing
_UNASSIGNABLE = 1e9  # cost of a pair outside the gate
_LOG_2PI_2D = 2.0 * np.log(2.0 * np.pi)
# A pose's uncertainty counts as having only grown when no direction of it shrank by more than
# this part of its largest: iSAM2's relinearization moves a marginal a little either way.
_SHRUNK = 0.05


def mahalanobis(offsets: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distance of each offset (..., 3) under its covariance (..., 3, 3)."""
    solved = np.linalg.solve(covariances, offsets[..., None])[..., 0]
    return np.einsum("...i,...i->...", offsets, solved)


def classes_compatible(a: str, b: str) -> bool:
    """Whether a detection of class `a` may be of a landmark of class `b`. Dock shapes are one
    family: a T seen from its side looks straight and a U from its closed end too, so the shape
    is the landmark's vote over its views (`Landmark.vote`), not a gate on association."""
    return a == b or "unknown" in (a, b) or (a in DOCK_CLASSES and b in DOCK_CLASSES)


@dataclass
class Observation:
    """One detection in the map frame, as placed with the pose estimate of its capture time."""

    stamp: float
    position: np.ndarray  # map, m
    covariance: np.ndarray  # map, m^2 (detection and pose uncertainty)
    sensor_covariance: np.ndarray  # map axes, m^2: the detection's alone, without the pose's
    body_position: np.ndarray  # base_link, m
    body_covariance: np.ndarray  # base_link, m^2
    object_class: str
    track_id: str | None = None
    index: int = -1  # position in its FeatureArray
    extent: np.ndarray | None = None  # m, length/width/height if the detector gave one
    # From a sensor that sees no height (its factor: slam.hull): the sigma of a new landmark's
    # height prior, its detector's planar_height_sigma; None for a 3-D detection.
    height_sigma: float | None = None
    detector: str = ""  # the FeatureArray's detector
    confidence: float = 1.0  # the detector's, in its class
    origin: np.ndarray | None = None  # map, m: where base_link was, as it was placed
    # 6x6, map axes, position first: that pose's uncertainty, in `covariance` at the lever
    pose_covariance: np.ndarray | None = None


@dataclass
class Landmark:
    """An object on the map: static (a Point3 in the graph), or moving (a track), or tentative."""

    id: int
    object_class: str
    state: str
    first_seen: float
    last_seen: float
    observations: int = 0
    history: deque = field(default_factory=lambda: deque(maxlen=20))
    track_ids: set = field(default_factory=set)
    # static: graph bookkeeping (iSAM2 factor indices, keyframes that observe it)
    factor_indices: list[int] = field(default_factory=list)
    keyframes: list[int] = field(default_factory=list)
    # moving: constant-velocity Kalman filter state [x y z vx vy vz] at `track_stamp`
    track_state: np.ndarray | None = None
    track_covariance: np.ndarray | None = None
    track_stamp: float = 0.0
    became_moving: float | None = None
    # static: the newest sighting of a motion test that called it moving, until a window of
    # sightings all later than that one answers (`LandmarkBook.motion_confirmed`)
    moving_suspect_since: float | None = None
    extent: np.ndarray | None = None
    sources: set = field(default_factory=set)  # the detectors that saw it
    charted: int | None = None  # the MMSI of the aid to navigation whose position is its prior
    class_votes: dict[str, float] = field(default_factory=dict)  # class -> summed confidence

    def vote(self, votes: dict[str, float]) -> None:
        """Add sightings' class votes; the class is the one with the most confidence behind it
        (ties to the earlier class), "unknown" until a sighting names one."""
        for object_class, weight in votes.items():
            if object_class != "unknown":
                self.class_votes[object_class] = self.class_votes.get(object_class, 0.0) + weight
        if self.class_votes:
            self.object_class = max(self.class_votes, key=self.class_votes.__getitem__)

    def tentative_estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """Information-weighted mean of the observations so far."""
        return _weighted_mean(
            [o.position for o in self.history], [o.covariance for o in self.history]
        )

    def seen_from(self, now: Observation) -> tuple[np.ndarray, np.ndarray] | None:
        """The tentative's position as `now`'s pose places it, and its covariance relative to
        that pose: each sighting's own, plus what the pose's uncertainty gained since (the part
        they share cancels). None where that is unknown (see `relative_covariance`)."""
        return self.seen_from_frame([now])[0]

    def seen_from_frame(self, frame: list[Observation]) -> list[tuple | None]:
        """`seen_from` each detection of a frame placed from one pose: what that pose gained
        since each sighting is worked out once, not again for every detection (a frame of 20
        detections near 10 tentatives took 90 ms so on the daemon's core)."""
        first = frame[0]
        if any(
            not np.array_equal(o.origin, first.origin)
            or not np.array_equal(o.pose_covariance, first.pose_covariance)
            for o in frame[1:]
        ):
            return [self.seen_from(now) for now in frame]
        if first.pose_covariance is None:
            return [None] * len(frame)
        history = list(self.history)
        known, gained, grown = _pose_gain(history, first.origin, first.pose_covariance)
        if len(known) < len(history) or not grown.all():
            return [None] * len(frame)
        positions = np.array([o.position for o in history])
        levers = np.array([now.position - now.origin for now in frame])
        # (detections, sightings, 3, 3): each sighting's covariance relative to each detection
        covariances = np.array([o.sensor_covariance for o in history]) + pose_part_each(
            levers, gained
        )
        informations = np.linalg.inv(covariances)
        covariance = np.linalg.inv(informations.sum(axis=1))
        means = np.einsum(
            "dij,dj->di", covariance, np.einsum("dnij,nj->di", informations, positions)
        )
        return list(zip(means, covariance, strict=True))


def _weighted_mean(positions, covariances) -> tuple[np.ndarray, np.ndarray]:
    informations = np.linalg.inv(np.asarray(covariances))
    covariance = np.linalg.inv(informations.sum(axis=0))
    return covariance @ np.einsum("nij,nj->i", informations, np.asarray(positions)), covariance


def relative_covariance(seen: Observation, now: Observation) -> np.ndarray | None:
    """The covariance of `seen`'s placement relative to `now`'s pose: `seen`'s own, plus the pose
    uncertainty that dead reckoning added between the two (the pose's error at `seen` moves
    both placements alike, its heading swung through the vessel's displacement). None when the
    pose's uncertainty did not only grow in between (a fix or a loop closure came): how much
    of it the two share is then unknown, and both placements count it whole.

    Without this a tentative seen 0.2 s earlier from a pose that has drifted for minutes is
    placed with that drift twice over, and its gate takes the trees beside it."""
    return relative_covariances([seen], now)[0]


def relative_covariances(seen: list[Observation], now: Observation) -> list[np.ndarray | None]:
    """`relative_covariance` of each of `seen`, in one batch of numpy calls: a tentative's 20
    sightings one by one took most of the time the daemon spent placing a frame."""
    covariances: list[np.ndarray | None] = [None] * len(seen)
    if now.pose_covariance is None:
        return covariances
    known, gained, grown = _pose_gain(seen, now.origin, now.pose_covariance)
    if not known:
        return covariances
    relative = np.array([seen[k].sensor_covariance for k in known])
    relative += pose_part(now.position - now.origin, gained)
    for k, only_grew, covariance in zip(known, grown, relative, strict=True):
        if only_grew:
            covariances[k] = covariance
    return covariances


def _pose_gain(
    seen: list[Observation], origin: np.ndarray, pose_covariance: np.ndarray
) -> tuple[list[int], np.ndarray, np.ndarray]:
    """For each of `seen` placed from a pose with a known uncertainty (their indices): what
    dead reckoning added to it by a pose at `origin` with `pose_covariance` (6x6, map axes,
    position first), and whether it only grew (see `relative_covariance`)."""
    known = [k for k, o in enumerate(seen) if o.pose_covariance is not None]
    if not known:
        return known, np.empty((0, 6, 6)), np.empty(0, dtype=bool)
    carried = np.tile(np.eye(6), (len(known), 1, 1))
    # dt_now = dt + dtheta x displacement
    carried[:, :3, 3:] = -skews(origin - np.array([seen[k].origin for k in known]))
    before = np.array([seen[k].pose_covariance for k in known])
    gained = pose_covariance - carried @ before @ carried.transpose(0, 2, 1)
    gained = 0.5 * (gained + gained.transpose(0, 2, 1))
    values, vectors = np.linalg.eigh(gained)
    largest = np.maximum(values[:, -1], np.linalg.eigvalsh(pose_covariance)[-1])
    grown = values[:, 0] >= -_SHRUNK * largest
    gained = (vectors * np.clip(values, 0.0, None)[:, None, :]) @ vectors.transpose(0, 2, 1)
    return known, gained, grown


class ConstantVelocity:
    """White-acceleration constant-velocity model in the map frame (thesis eq. 3.1, done right)."""

    def __init__(self, acceleration_sigma: float) -> None:
        self.q = acceleration_sigma**2

    def predict(self, state: np.ndarray, covariance: np.ndarray, dt: float):
        transition = np.eye(6)
        transition[:3, 3:] = np.eye(3) * dt
        noise = np.zeros((6, 6))
        noise[:3, :3] = np.eye(3) * dt**3 / 3
        noise[:3, 3:] = noise[3:, :3] = np.eye(3) * dt**2 / 2
        noise[3:, 3:] = np.eye(3) * dt
        return transition @ state, transition @ covariance @ transition.T + self.q * noise

    @staticmethod
    def update(state, covariance, position, position_covariance):
        observation = np.hstack([np.eye(3), np.zeros((3, 3))])
        innovation = position - observation @ state
        s = observation @ covariance @ observation.T + position_covariance
        gain = covariance @ observation.T @ np.linalg.inv(s)
        state = state + gain @ innovation
        covariance = (np.eye(6) - gain @ observation) @ covariance
        return state, 0.5 * (covariance + covariance.T)


def fit_velocity(history) -> tuple[np.ndarray, np.ndarray] | None:
    """Generalized least-squares horizontal velocity (m/s) of the observations, with covariance.

    Each sighting is weighted by its full horizontal covariance: a far detection's error lies
    along its line of sight, several times its error across, and a weight from the trace alone
    reads range noise as motion along that line (a moored boat 55 m off, seen from a turning
    vessel, came out at 1 m/s, 4.4 sigma)."""
    if len(history) < 3 or history[-1].stamp - history[0].stamp < 1.0:
        return None
    t = np.array([o.stamp for o in history])
    t = t - t.mean()
    informations = np.linalg.inv(np.array([o.covariance[:2, :2] for o in history]))
    positions = np.array([o.position[:2] for o in history])
    # Unknowns [x0, y0, vx, vy]; sighting i's rows are [I, t_i I].
    design = np.zeros((len(t), 2, 4))
    design[:, :, :2] = np.eye(2)
    design[:, :, 2:] = np.eye(2) * t[:, None, None]
    weighted = np.einsum("nij,njk->nik", informations, design)  # W_i H_i
    normal = np.einsum("nji,njk->ik", design, weighted)
    coefficients = np.linalg.solve(normal, np.einsum("nji,nj->i", weighted, positions))
    covariance = np.linalg.inv(normal)
    # Inflate by the fit's own scatter so an unmodelled error is not read as certainty.
    residuals = positions - design @ coefficients
    chi2 = float(np.einsum("ni,nij,nj->", residuals, informations, residuals))
    scatter = chi2 / max(2 * len(t) - 4, 1)
    return coefficients[2:], covariance[2:, 2:] * max(scatter, 1.0)


class LastSeen:
    """Every landmark's last sighting (horizontal, map) in one array, kept up as sightings come:
    the association's pre-filter is then one vectorized distance, with nothing gathered from
    the landmarks per frame (10,000 of them took 15 ms a frame to gather)."""

    def __init__(self) -> None:
        self.ids: list[int] = []
        self._rows: dict[int, int] = {}
        self._xy = np.empty((64, 2))

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def xy(self) -> np.ndarray:
        return self._xy[: len(self.ids)]

    def set(self, landmark_id: int, xy: np.ndarray) -> None:
        row = self._rows.get(landmark_id)
        if row is None:
            row = len(self.ids)
            if row == len(self._xy):  # doubling: appends cost O(1) amortized
                self._xy = np.vstack([self._xy, np.empty_like(self._xy)])
            self.ids.append(landmark_id)
            self._rows[landmark_id] = row
        self._xy[row] = xy

    def remove(self, landmark_id: int) -> None:
        """The last row takes the removed one's place."""
        row = self._rows.pop(landmark_id, None)
        if row is None:
            return
        last = self.ids.pop()
        if last != landmark_id:
            self.ids[row] = last
            self._rows[last] = row
            self._xy[row] = self._xy[len(self.ids)]


class LandmarkBook:
    """All objects seen so far and the association of new detections to them."""

    def __init__(self, config: LandmarkConfig) -> None:
        self.config = config
        self._landmarks: dict[int, Landmark] = {}
        self._last_seen: LastSeen | None = LastSeen()  # None: rebuilt when next needed
        self.dropped_tracks: list[Landmark] = []
        self.motion = ConstantVelocity(config.track_acceleration_sigma)
        self._next_id = 0
        # For each watcher (`watch`), the ids changed (observed, confirmed, tracked, charted,
        # merged, gone) since it last took them: a consumer of the map's changes costs what
        # changed, not the map's size.
        self._changed: dict[str, set[int]] = {}
        # Ids by state, kept as states change (None: sorted out when next asked): status counts
        # them after every update, expiry looks only at tentatives and tracks after each frame.
        self._by_state: dict[str, set[int]] | None = {}
        self.gate = float(chi2.ppf(config.gate_probability, 3))
        # An unmatched detection this close to a mapped object is its outlier, not a new object.
        self._exclusion = float(chi2.ppf(1 - (1 - config.gate_probability) ** 2, 3))
        self.exclusion_2d = float(chi2.ppf(1 - (1 - config.gate_probability) ** 2, 2))
        self._moving_gate = float(chi2.ppf(config.moving_probability, 2))
        self._moving_gate_at_once = float(chi2.ppf(1 - (1 - config.moving_probability) ** 2, 2))
        # A new object's cost beside a match's (both -2 log of a density per m^2, horizontal).
        self._new_cost = -2.0 * np.log(config.new_object_density)

    @property
    def landmarks(self) -> dict[int, Landmark]:
        return self._landmarks

    @landmarks.setter
    def landmarks(self, landmarks: dict[int, Landmark]) -> None:
        """A whole book from elsewhere (the live map's copy of the estimator's)."""
        self._landmarks = landmarks
        self._last_seen = None
        self._by_state = None

    def apply(self, changed: dict[int, Landmark], removed) -> None:
        """Changes to a book from elsewhere (the live map's, from the estimator's change
        messages): landmarks new or changed, then those gone; its ids by state kept up."""
        for landmark_id, landmark in changed.items():
            before = self._landmarks.get(landmark_id)
            if before is not None:
                self.ids_in(before.state).discard(landmark_id)
            self._landmarks[landmark_id] = landmark
            self.ids_in(landmark.state).add(landmark_id)
        for landmark_id in removed:
            gone = self._landmarks.pop(landmark_id, None)
            if gone is not None:
                self.ids_in(gone.state).discard(landmark_id)
        self._last_seen = None

    def ids_in(self, state: str) -> set[int]:
        """The ids of the live landmarks in `state`."""
        if self._by_state is None:
            self._by_state = {}
            for landmark in self._landmarks.values():
                self._by_state.setdefault(landmark.state, set()).add(landmark.id)
        return self._by_state.setdefault(state, set())

    def state_counts(self) -> dict[str, int]:
        """Live landmarks by state (those with any)."""
        self.ids_in(STATIC)  # sorted out, if need be
        return {state: len(ids) for state, ids in self._by_state.items() if ids}

    def watch(self, watcher: str) -> None:
        """Keep for `watcher` the ids of the landmarks changed from now on, starting with every
        landmark the book holds (`take_changed`); a second call starts it afresh."""
        self._changed[watcher] = set(self._landmarks)

    def take_changed(self, watcher: str) -> set[int]:
        """The ids changed since `watcher` last took them (or began to `watch`)."""
        changed, self._changed[watcher] = self._changed[watcher], set()
        return changed

    def _touch(self, landmark_id: int) -> None:
        for changed in self._changed.values():
            changed.add(landmark_id)

    def _forget(self, landmark_id: int) -> Landmark:
        self._touch(landmark_id)
        if self._last_seen is not None:
            self._last_seen.remove(landmark_id)
        self.ids_in(self._landmarks[landmark_id].state).discard(landmark_id)
        return self._landmarks.pop(landmark_id)

    def last_seen(self) -> LastSeen:
        if self._last_seen is None:
            self._last_seen = LastSeen()
            for landmark in self._landmarks.values():
                self._last_seen.set(landmark.id, landmark.history[-1].position[:2])
        return self._last_seen

    def new_landmark(self, observation: Observation, state: str = TENTATIVE) -> Landmark:
        landmark = Landmark(
            self._next_id,
            observation.object_class,
            state,
            observation.stamp,
            observation.stamp,
            history=deque(maxlen=self.config.history),
        )
        self._next_id += 1
        self.ids_in(state).add(landmark.id)
        self.landmarks[landmark.id] = landmark
        self.record(landmark, observation)
        return landmark

    def record(self, landmark: Landmark, observation: Observation) -> None:
        self._touch(landmark.id)
        landmark.history.append(observation)
        if self._last_seen is not None:
            self._last_seen.set(landmark.id, observation.position[:2])
        landmark.observations += 1
        landmark.last_seen = max(landmark.last_seen, observation.stamp)
        if observation.track_id is not None:
            landmark.track_ids.add(observation.track_id)
        if observation.detector:
            landmark.sources.add(observation.detector)
        if observation.extent is not None:
            landmark.extent = observation.extent
        landmark.vote({observation.object_class: observation.confidence})

    def merge(self, kept: Landmark, dropped: Landmark) -> None:
        """Two entries of one object: `dropped` leaves the book, its sightings count for `kept`."""
        self._forget(dropped.id)
        self._touch(kept.id)
        kept.observations += dropped.observations
        kept.track_ids |= dropped.track_ids
        kept.sources |= dropped.sources
        kept.vote(dropped.class_votes)
        kept.first_seen = min(kept.first_seen, dropped.first_seen)
        kept.last_seen = max(kept.last_seen, dropped.last_seen)

    def recent_observations(self, landmark: Landmark, stamp: float) -> int:
        """Observations within the confirmation window before `stamp`."""
        window = self.config.confirm_window
        return sum(1 for o in landmark.history if stamp - o.stamp <= window)

    def set_state(self, landmark: Landmark, state: str) -> None:
        self._touch(landmark.id)
        self.ids_in(landmark.state).discard(landmark.id)
        self.ids_in(state).add(landmark.id)
        landmark.state = state

    def set_charted(self, landmark: Landmark, mmsi: int | None) -> None:
        self._touch(landmark.id)
        landmark.charted = mmsi

    def live(self, state: str | None = None) -> list[Landmark]:
        return [lm for lm in self.landmarks.values() if state is None or lm.state == state]

    def track_at(self, landmark: Landmark, stamp: float) -> tuple[np.ndarray, np.ndarray]:
        return self.motion.predict(
            landmark.track_state, landmark.track_covariance, stamp - landmark.track_stamp
        )

    # ------------------------------------------------------------------ association

    def associate(self, observations: list[Observation], static_estimates) -> list[int | None]:
        """One-to-one assignment of a frame's detections (Hungarian on the negative
        log-likelihood, gated, classes compatible; a matching detector track id lowers the
        cost). Returns for each detection a landmark id, None for a new object, or AMBIGUOUS
        for an unmatched detection too close to a mapped object to be a new one.

        `static_estimates(landmarks, observations)` gives static landmarks' id -> (position,
        covariance of the offset from the vessel): the landmark's and the pose's uncertainty
        with their correlation; it may leave out those out of reach of every observation.
        Without the correlation, a vessel far from where its map began sees every landmark
        through its own drift twice over, and the gate opens onto the neighbouring objects.
        """
        if not self.landmarks or not observations:
            return [None] * len(observations)
        candidates = self.nearby(observations)
        if not candidates:
            return [None] * len(observations)
        estimates = self._candidate_estimates(candidates, observations, static_estimates)
        cost, mapped_distance = self._costs(observations, candidates, estimates)
        # Each detection may also be a new object (its own column, at the cost of a new
        # object's density): a vague candidate whose gate holds it is taken only where it
        # explains the detection better than a new object would.
        new = np.full((len(observations), len(observations)), _UNASSIGNABLE)
        np.fill_diagonal(new, self._new_cost)
        rows, cols = linear_sum_assignment(np.hstack([cost, new]))
        result: list[int | None] = [None] * len(observations)
        taken = np.zeros(len(candidates), dtype=bool)
        for i, j in zip(rows, cols, strict=True):
            if j < len(candidates) and cost[i, j] < _UNASSIGNABLE:
                result[i] = candidates[j].id
                taken[j] = True
        for i in range(len(observations)):
            # Near a mapped object that no other detection of this frame claimed: its outlier.
            # Near one already claimed: a second object beside it, which may be new.
            if result[i] is None and np.any(mapped_distance[i, ~taken] < self._exclusion):
                result[i] = AMBIGUOUS
        return result

    def _costs(self, observations, candidates, estimates) -> tuple[np.ndarray, np.ndarray]:
        """The assignment's cost matrix, and each detection's distance to each mapped
        (static or moving) candidate, for the exclusion test. Every pair's distance in one
        batched solve: a large map's frame has thousands of pairs."""
        cost = np.full((len(observations), len(candidates)), _UNASSIGNABLE)
        mapped_distance = np.full((len(observations), len(candidates)), np.inf)
        known = [j for j, estimate in enumerate(estimates) if estimate is not None]
        if not known:
            return cost, mapped_distance
        means, covariances, relative = self._pair_estimates(
            observations, [candidates[j] for j in known], [estimates[j] for j in known]
        )
        # A relative estimate already holds the pose's part: only the detection's own is added.
        own = np.array([[o.sensor_covariance, o.covariance] for o in observations])
        own = np.where(relative[..., None, None], own[:, None, 0], own[:, None, 1])
        innovation = np.array([o.position for o in observations])[:, None, :] - means
        innovation_covariance = own + covariances
        distance = mahalanobis(innovation, innovation_covariance)
        _, log_det_xy = np.linalg.slogdet(innovation_covariance[..., :2, :2])
        for column, j in enumerate(known):
            landmark = candidates[j]
            for i, observation in enumerate(observations):
                if not classes_compatible(observation.object_class, landmark.object_class):
                    continue
                if landmark.state != TENTATIVE:
                    mapped_distance[i, j] = distance[i, column]
                if distance[i, column] > self.gate:
                    continue
                # Negative log-likelihood (horizontal density; the height's distance counts),
                # not bare Mahalanobis distance: otherwise a vague tentative (large covariance)
                # steals detections from a well-known landmark.
                likelihood_cost = distance[i, column] + log_det_xy[i, column] + _LOG_2PI_2D
                if observation.track_id is not None and observation.track_id in landmark.track_ids:
                    likelihood_cost += 2.0 * np.log(self.config.track_id_bonus)
                cost[i, j] = likelihood_cost
        return cost, mapped_distance

    @staticmethod
    def _pair_estimates(observations, candidates, estimates):
        """Each (detection, candidate) pair's candidate position and covariance, and whether
        that covariance is relative to the detection's pose. A static landmark's is (its joint
        with the pose); a tentative's is where `Landmark.seen_from` knows it, a moving one's
        never (a track is filtered in the map frame)."""
        shape = (len(observations), len(candidates))
        means = np.broadcast_to(np.array([mean for mean, _ in estimates]), (*shape, 3)).copy()
        covariances = np.array([covariance for _, covariance in estimates])
        covariances = np.broadcast_to(covariances, (*shape, 3, 3)).copy()
        relative = np.zeros(shape, dtype=bool)
        for j, landmark in enumerate(candidates):
            if landmark.state == STATIC:
                relative[:, j] = True
            elif landmark.state == TENTATIVE:
                for i, seen in enumerate(landmark.seen_from_frame(observations)):
                    if seen is not None:
                        means[i, j], covariances[i, j] = seen
                        relative[i, j] = True
        return means, covariances, relative

    def nearby(self, observations: list[Observation]) -> list[Landmark]:
        """Landmarks last seen within `association_radius` of any detection (in the book's
        order): a cheap pre-filter so a frame is not compared with every object of a large
        map."""
        last, radius = self.last_seen(), self.config.association_radius
        if not len(last):
            return []
        # Each landmark's nearest detection, by a KD-tree on the frame's few detections: no
        # landmarks-by-detections matrix.
        gaps, _ = cKDTree([o.position[:2] for o in observations]).query(
            last.xy, distance_upper_bound=radius * (1 + 1e-12)
        )
        kept = {last.ids[row] for row in np.flatnonzero(gaps <= radius)}
        return [lm for lid, lm in self._landmarks.items() if lid in kept]

    def _candidate_estimates(self, candidates: list[Landmark], observations, static_estimates):
        """Each candidate's (position, covariance), None for a static one out of reach."""
        stamp = observations[0].stamp
        statics = static_estimates([lm for lm in candidates if lm.state == STATIC], observations)
        estimates = []
        for landmark in candidates:
            if landmark.state == STATIC:
                estimates.append(statics.get(landmark.id))
            elif landmark.state == MOVING:
                state, covariance = self.track_at(landmark, stamp)
                estimates.append((state[:3], covariance[:3, :3]))
            else:
                estimates.append(landmark.tentative_estimate())
        return estimates

    # ------------------------------------------------------------------ motion

    def is_moving(self, landmark: Landmark, movable: bool) -> bool:
        """Significance test on the fitted velocity, gated by the class prior (docks never move)."""
        return self._motion_statistic(landmark, movable) > self._moving_gate

    def motion_confirmed(self, landmark: Landmark, movable: bool) -> bool:
        """Whether a mapped object has started to move: one window of sightings says so at the
        false-alarm rate of two, or two windows that share no sighting both say so at the
        usual one. A static object is tested at every sighting, on windows that overlap all
        but one, so a single test's false-alarm rate comes round about once a window's length:
        a moored boat 55 m off, seen for a minute, was called moving on 1.3 s of range noise.
        A vessel that casts off passes the strict test within a second, before it has left its
        mapped position's gate; one that drifts off slowly, the second window."""
        statistic = self._motion_statistic(landmark, movable)
        if statistic > self._moving_gate_at_once:
            return True
        suspect = landmark.moving_suspect_since
        if suspect is not None and landmark.history[0].stamp <= suspect:
            return False  # the window still holds sightings of the test that raised it
        moving = statistic > self._moving_gate
        if suspect is None:
            landmark.moving_suspect_since = landmark.history[-1].stamp if moving else None
            return False
        landmark.moving_suspect_since = None
        return moving

    def _motion_statistic(self, landmark: Landmark, movable: bool) -> float:
        """The fitted velocity's squared Mahalanobis norm; 0 where it cannot be tested or is
        below `min_speed`."""
        if not movable or landmark.object_class in DOCK_CLASSES:
            return 0.0
        fit = fit_velocity(landmark.history)
        if fit is None or np.linalg.norm(fit[0]) <= self.config.min_speed:
            return 0.0
        velocity, covariance = fit
        return float(velocity @ np.linalg.solve(covariance, velocity))

    def start_track(self, landmark: Landmark) -> None:
        last = landmark.history[-1]
        fit = fit_velocity(landmark.history)
        velocity = np.zeros(3)
        velocity_covariance = np.eye(3) * 4.0
        if fit is not None:
            velocity[:2] = fit[0]
            velocity_covariance[:2, :2] = fit[1] + np.eye(2) * 0.01
        self.set_state(landmark, MOVING)
        landmark.became_moving, landmark.moving_suspect_since = last.stamp, None
        landmark.track_state = np.concatenate([last.position, velocity])
        landmark.track_covariance = np.zeros((6, 6))
        landmark.track_covariance[:3, :3] = last.covariance
        landmark.track_covariance[3:, 3:] = velocity_covariance
        landmark.track_stamp = last.stamp

    def update_track(self, landmark: Landmark, observation: Observation) -> None:
        self._touch(landmark.id)
        state, covariance = self.track_at(landmark, observation.stamp)
        landmark.track_state, landmark.track_covariance = self.motion.update(
            state, covariance, observation.position, observation.covariance
        )
        landmark.track_stamp = observation.stamp

    def expire(self, stamp: float) -> None:
        """Unconfirmed tentatives expire; unseen tracks leave the live map (kept in history).
        Asked after every frame: only they are looked at (in the book's order), not the map."""
        for landmark_id in sorted(self.ids_in(TENTATIVE) | self.ids_in(MOVING)):
            landmark = self._landmarks[landmark_id]
            age = stamp - landmark.last_seen
            if landmark.state == TENTATIVE and age > self.config.confirm_window:
                self._forget(landmark.id)
            elif landmark.state == MOVING and age > self.config.track_timeout:
                self.dropped_tracks.append(self._forget(landmark.id))
