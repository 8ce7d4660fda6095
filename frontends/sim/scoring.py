"""Scoring a landmark map against the simulator's world (for tests and benchmarks)."""

from __future__ import annotations

from collections import Counter, defaultdict
from dataclasses import dataclass

import numpy as np

from frontends.sim.simulator import SimulatedRun
from slam.estimator import Estimator
from slam.evaluation import reframe
from slam.geodesy import Datum, LocalFrame
from slam.landmarks import MOVING

# The thesis's four experiments (4.2.1-4.2.4) as simulated scenarios, and a cluttered buoy field.
LANDMARK_SCENARIOS = (
    "thesis-manual-L",
    "thesis-three-docks",
    "thesis-moving-ship",
    "thesis-atlantis",
    "cluttered-buoys",
)


@dataclass
class MapScore:
    matched: dict[str, int]  # true object id -> landmark id
    errors: dict[str, np.ndarray]  # true object id -> landmark - truth (m, truth frame)
    sigmas: dict[str, np.ndarray]  # true object id -> marginal sigmas (m)
    unmatched_landmarks: list[int]  # landmarks with no true object within 3 sigma (false)
    duplicates: list[str]  # true objects with more than one landmark
    expected: list[str]  # static objects seen often enough to be mapped

    @property
    def rmse(self) -> float:
        return self.rmse_of(self.errors)

    def rmse_of(self, ids) -> float:
        """Horizontal RMSE of the matched objects among `ids` (0 for none)."""
        errors = [self.errors[i][:2] for i in ids if i in self.errors]
        return float(np.sqrt(np.mean([np.sum(e**2) for e in errors]))) if errors else 0.0


def observed_counts(run: SimulatedRun) -> Counter:
    return Counter(i for truth in run.detection_truth for i in truth.object_ids if i is not None)


def score_map(estimator: Estimator, run: SimulatedRun, min_observations: int = 30) -> MapScore:
    return score_positions(
        estimator.mapped_landmarks(), estimator.local_frame, run, min_observations
    )


def score_positions(
    mapped: dict[int, tuple[np.ndarray, np.ndarray]],
    frame: LocalFrame,
    run: SimulatedRun,
    min_observations: int = 30,
) -> MapScore:
    """Match mapped points (id -> position, covariance in `frame`) to the static true objects."""
    truth_frame = LocalFrame(Datum(*run.scenario.datum))
    static_truth = {o.id: np.array(o.position) for o in run.scenario.objects if not any(o.velocity)}
    seen = observed_counts(run)
    expected = [i for i in static_truth if seen[i] >= min_observations]
    claims: dict[str, list[int]] = defaultdict(list)
    errors, sigmas, unmatched = {}, {}, []
    for landmark_id, (position, covariance) in mapped.items():
        here = reframe(np.array([position]), frame, truth_frame)[0]
        sigma = np.sqrt(np.diag(covariance))
        best = min(
            static_truth, key=lambda i: np.linalg.norm(static_truth[i][:2] - here[:2]), default=None
        )
        error = here - static_truth[best] if best else None
        if best is None or np.any(np.abs(error[:2]) > 3 * sigma[:2] + 1e-9):
            unmatched.append(landmark_id)
            continue
        claims[best].append(landmark_id)
        errors[best], sigmas[best] = error, sigma
    duplicates = [i for i, ids in claims.items() if len(ids) > 1]
    matched = {i: ids[0] for i, ids in claims.items()}
    return MapScore(matched, errors, sigmas, unmatched, duplicates, expected)


@dataclass
class TrackScore:
    """The tracks (moving landmarks) made over a run against the true movers."""

    seen: list[str]  # movers detected at least `min_observations` times
    tracked: dict[str, list[int]]  # mover id -> the tracks made of it
    false_tracks: list[int]  # tracks of no mover (a moored boat taken for a moving one)
    speed_errors: list[float]  # m/s, |track velocity - true velocity| at each track's end


def score_tracks(estimator: Estimator, run: SimulatedRun, min_observations: int = 30):
    """Each track the book made (still live or dropped after its timeout) matched, at its last
    update, to the nearest true mover within 5 m, its velocity compared with the mover's."""
    book = estimator.landmarks
    tracks = [*book.dropped_tracks, *(book.landmarks[i] for i in book.ids_in(MOVING))]
    truth_frame = LocalFrame(Datum(*run.scenario.datum))
    movers = {o.id: o for o in run.scenario.objects if any(o.velocity)}
    seen = observed_counts(run)
    tracked: dict[str, list[int]] = defaultdict(list)
    false_tracks, speed_errors = [], []
    for track in tracks:
        t = track.track_stamp - run.scenario.start_time
        here = reframe(track.track_state[None, :3], estimator.local_frame, truth_frame)[0]
        distance = {
            i: np.linalg.norm(np.array(o.position_at(t))[:2] - here[:2]) for i, o in movers.items()
        }
        best = min(distance, key=distance.get, default=None)
        if best is None or distance[best] > 5.0:
            false_tracks.append(track.id)
            continue
        tracked[best].append(track.id)
        error = track.track_state[3:5] - np.array(movers[best].velocity[:2])
        speed_errors.append(float(np.linalg.norm(error)))
    often = [i for i in movers if seen[i] >= min_observations]
    return TrackScore(often, dict(tracked), false_tracks, speed_errors)


def labelled_associations(estimator: Estimator, run: SimulatedRun):
    """(stamp, landmark id, true object id) of each association the estimator kept whose
    capture time holds one frame (the truth cannot tell two detectors' frames of one stamp
    apart); the landmark id is AMBIGUOUS for a refused outlier, the object None for a false
    detection."""
    by_stamp: dict[float, list] = {}
    for t in run.detection_truth:
        by_stamp.setdefault(t.stamp, []).append(t)
    for stamp, index, landmark_id in estimator.associations:
        frames = by_stamp.get(stamp, [])
        if len(frames) == 1:
            yield stamp, landmark_id, frames[0].object_ids[index]


def association_accuracy(estimator: Estimator, run: SimulatedRun) -> tuple[float, int]:
    """Share of associated detections whose landmark is (by majority) their true object."""
    labelled = [
        (landmark_id, object_id)
        for _, landmark_id, object_id in labelled_associations(estimator, run)
        if landmark_id >= 0
    ]
    votes: dict[int, Counter] = defaultdict(Counter)
    for landmark_id, object_id in labelled:
        votes[landmark_id][object_id] += 1
    correct = sum(1 for lid, oid in labelled if votes[lid].most_common(1)[0][0] == oid)
    return correct / max(len(labelled), 1), len(labelled)


@dataclass(frozen=True)
class IdentitySample:
    """At `stamp`, mapped vessel `landmark` is true object `object_id`; by AIS it is `got`
    (an MMSI, or None), where the truth says `expected` (None: that object transmits nothing a
    sensor could confirm)."""

    stamp: float
    object_id: str
    landmark: int
    expected: int | None
    got: int | None


def identity_samples(
    estimator: Estimator, run: SimulatedRun, within: float = 10.0
) -> list[IdentitySample]:
    """Each mapped vessel now, with its true object (the nearest vessel within `within` m) and
    the MMSI AIS gave it. A transmitter with a wrong position is expected to give none."""
    from slam.sensors.ais import vessel_estimates  # the estimator's own view of its vessels

    scenario = run.scenario
    t = estimator.now - scenario.start_time
    honest = {
        ais.object_id: ais.mmsi for ais in scenario.ais.transponders if not any(ais.position_offset)
    }
    vessels = [o for o in scenario.objects if o.object_class == "vessel"]
    truth = np.array([o.position_at(t)[:2] for o in vessels])
    truth_frame = LocalFrame(Datum(*scenario.datum))
    mapped = estimator.mapped_landmarks()
    samples = []
    for vessel in vessel_estimates(estimator.landmarks, mapped, estimator.now, estimator.config):
        here = reframe(vessel.position[None], estimator.local_frame, truth_frame)[0]
        gaps = np.linalg.norm(truth - here[:2], axis=1)
        if not len(gaps) or gaps.min() > within:
            continue
        obj = vessels[int(np.argmin(gaps))]
        got = estimator.identities.of_landmark.get(vessel.landmark)
        samples.append(
            IdentitySample(estimator.now, obj.id, vessel.landmark, honest.get(obj.id), got)
        )
    return samples
