"""The estimator's results, served while it works. No I/O.

`EstimatorSnapshot` is a picklable copy of what the map, pose and obstacle queries read, taken
by the estimator after an update. `LiveMap` answers those queries from the latest snapshot and,
with the inputs it has admitted since (IMU samples, detection frames), gives the fresh pose and
places new detections exactly as the estimator itself would (`slam.placement`). A service keeps
the estimator in another process, so an optimizer update never delays a query or a detection.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from slam.config import SlamConfig
from slam.frames import vessel_frames
from slam.geodesy import Datum, LocalFrame
from slam.intake import admit, decision_for
from slam.landmarks import MOVING, TENTATIVE, Landmark, LandmarkBook
from slam.measurements import Decision, FeatureArray, ImuSample, Measurement
from slam.placement import (
    LiveDetection,
    MotionState,
    PoseEstimate,
    Propagation,
    SampleTimeline,
    WaitingFrames,
    place_frame,
)
from slam.reorder import Watermark, known
from slam.sensors.ais import AisIdentities, AisTarget, AisTargets
from slam.sensors.imu import imu_params

if TYPE_CHECKING:  # the estimator does not import this module; the hint only names it
    from slam.estimator import Estimator


@dataclass(frozen=True)
class EstimatorSnapshot:
    """An estimator's results after its `updates`-th iSAM2 update (times: s since epoch)."""

    updates: int
    motion: MotionState | None
    keyframe: int
    keyframe_stamp: float | None
    initialized: bool
    georeferenced: bool
    datum: Datum | None
    # Live landmarks, slimmed for association; static: position, marginal covariance. Both None
    # when the snapshot carries `changes` instead, or the map is the previous snapshot's.
    landmarks: dict[int, Landmark] | None
    mapped: dict[int, tuple[np.ndarray, np.ndarray]] | None
    status: dict
    changes: MapChanges | None = None
    ais: AisChanges | None = None  # None: as the snapshot before


@dataclass(frozen=True)
class MapChanges:
    """The map since the snapshot before: landmarks new or changed (slimmed) and those gone;
    static positions new or moved, and those no longer static."""

    landmarks: dict[int, Landmark]
    removed: tuple[int, ...]
    mapped: dict[int, tuple[np.ndarray, np.ndarray]]
    unmapped: tuple[int, ...]


@dataclass(frozen=True)
class AisChanges:
    """AIS stations with reports since the snapshot before (copies), and who each mapped
    vessel is now."""

    targets: dict[int, AisTarget]
    of_landmark: dict[int, int]
    suspect: frozenset[int]


# A static landmark is sent again when it moved this far from where it was last sent, or its
# uncertainty changed by this share (so what was sent never lags by more).
MOVED = 0.01  # m
SENDER = "sender"  # the book's watcher for the map's sender
RESIZED = 0.1  # of the covariance's trace


class MapSender:
    """What a receiver was last sent of an estimator's map, and the changes since: the map
    crosses the process boundary in proportion to what changed, not to its size."""

    def __init__(self) -> None:
        self.fresh = True  # nothing sent yet: the first send is the whole map
        self._sent: set[int] = set()  # the landmarks the receiver holds
        self._mapped: dict[int, tuple[np.ndarray, float]] = {}  # id -> position, trace
        self._mapped_from = -1  # the refresh of the estimator's mapped landmarks last compared
        self._stations: dict[int, int] = {}  # MMSI -> its reports when last sent

    def everything(self, estimator: Estimator) -> tuple[dict, dict]:
        """The whole map (for a receiver starting afresh), remembered as sent."""
        self._sent, self._mapped, self._mapped_from = set(), {}, -1
        self._stations, self.fresh = {}, False
        estimator.landmarks.watch(SENDER)
        changes = self.changes(estimator)
        return changes.landmarks, changes.mapped

    def changes(self, estimator: Estimator) -> MapChanges:
        """What changed since the last send. The book says which landmarks changed (a frame's
        few), and the estimator which mapped positions it made again (an update's): a frame
        or an update costs what it changed, not the map's size."""
        book = estimator.landmarks
        changed, removed = {}, []
        for lid in sorted(book.take_changed(SENDER)):
            landmark = book.landmarks.get(lid)
            if landmark is not None:
                changed[lid] = _slim(landmark)
                self._sent.add(lid)
            elif lid in self._sent:
                removed.append(lid)
                self._sent.discard(lid)
        mapped, moved, unmapped = estimator.mapped_landmarks(), {}, ()
        serial, ids = estimator.mapped_changes(self._mapped_from)
        if serial != self._mapped_from:
            self._mapped_from = serial
            ids = sorted(set(mapped) | set(self._mapped) if ids is None else ids)
            moved = {
                lid: mapped[lid] for lid in ids if lid in mapped and self._moved(lid, *mapped[lid])
            }
            unmapped = tuple(lid for lid in ids if lid in self._mapped and lid not in mapped)
            for lid in unmapped:
                del self._mapped[lid]
        return MapChanges(changed, tuple(removed), moved, unmapped)

    def ais_changes(self, estimator: Estimator) -> AisChanges | None:
        """The stations heard since the last send, or None when nothing is new."""
        targets = estimator.ais_targets.targets
        new = {
            mmsi: _copy(target)
            for mmsi, target in targets.items()
            if self._stations.get(mmsi) != target.reports
        }
        self._stations.update({mmsi: target.reports for mmsi, target in new.items()})
        identities = estimator.identities
        ais = AisChanges(new, dict(identities.of_landmark), frozenset(identities.suspect))
        return ais if new or targets else None

    def _moved(self, lid: int, position: np.ndarray, covariance: np.ndarray) -> bool:
        trace = float(np.trace(covariance))
        sent = self._mapped.get(lid)
        if sent is not None:
            offset = float(np.linalg.norm(position - sent[0]))
            if offset <= MOVED and abs(trace - sent[1]) <= RESIZED * sent[1]:
                return False
        self._mapped[lid] = (np.array(position), trace)
        return True


def snapshot_of(
    estimator: Estimator, sender: MapSender | None = None, with_map: bool = True
) -> EstimatorSnapshot:
    """The results of `estimator` as they stand, with the whole map; with a `sender`, with the
    map's changes since what it sent (the whole map the first time); without the map
    (`with_map=False`) when the receiver has it from the same `map_version`."""
    landmarks = mapped = changes = ais = None
    if with_map and sender is None:
        landmarks = {lm.id: _slim(lm) for lm in estimator.landmarks.live()}
        mapped = dict(estimator.mapped_landmarks())
        ais = MapSender().ais_changes(estimator)
    elif with_map and sender.fresh:
        landmarks, mapped = sender.everything(estimator)
        ais = sender.ais_changes(estimator)
    elif with_map:
        changes = sender.changes(estimator)
        ais = sender.ais_changes(estimator)
    frame = estimator.local_frame
    return EstimatorSnapshot(
        updates=estimator.updates,
        motion=estimator.motion_state(),
        keyframe=estimator.num_keyframes - 1,
        keyframe_stamp=estimator.keyframe_stamps[-1] if estimator.keyframe_stamps else None,
        initialized=estimator.initialized,
        georeferenced=estimator.georeferenced,
        datum=None if frame is None else frame.datum,
        landmarks=landmarks,
        mapped=mapped,
        status=estimator.status(),
        changes=changes,
        ais=ais,
    )


def _copy(target: AisTarget) -> AisTarget:
    return dataclasses.replace(target, static=dict(target.static))


def _slim(landmark: Landmark) -> Landmark:
    """What association reads: the last observation (a tentative's estimate is the mean of all of
    them), not the graph bookkeeping that grows with the mission. Copying observations was most
    of the cost of a snapshot (pickled 25 times a second)."""
    kept = landmark.history if landmark.state == TENTATIVE else list(landmark.history)[-1:]
    return dataclasses.replace(
        landmark,
        factor_indices=[],
        keyframes=[],
        history=deque(kept, maxlen=landmark.history.maxlen),
    )


def _apply_mapped(changes: MapChanges, mapped: dict) -> None:
    """In place: the map is this process's own copy, read by queries between updates."""
    mapped.update(changes.mapped)
    for lid in changes.unmapped:
        mapped.pop(lid, None)


class LiveMap:
    """A `MapView` (what the map, pose and obstacle queries read) from the latest
    `EstimatorSnapshot` and the inputs admitted since."""

    def __init__(self, config: SlamConfig) -> None:
        self.config = config
        self._frames = vessel_frames(config)
        self._imu_params = imu_params(config, self._frames)
        self._clock = Watermark.from_config(config.estimator)
        self._snapshot: EstimatorSnapshot | None = None
        self._propagation: Propagation | None = None
        self._imu = SampleTimeline()
        self._waiting = WaitingFrames()
        self.landmarks = LandmarkBook(config.landmarks)
        self.local_frame: LocalFrame | None = None
        self.ais_targets = AisTargets(config)
        self.identities = AisIdentities(config)
        self._changed: set[int] | None = None  # since `take_changed`; None: every landmark

    # ---------------------------------------------------------------- inputs

    def admit(self, measurement: Measurement, received_at: float | None = None) -> Decision:
        """The estimator's own intake decision (`slam.intake.admit`), taken on the same
        arrival sequence; an admitted IMU sample or frame is used at once."""
        refusal = admit(self.config, measurement, received_at, self._clock)
        if refusal is not None:
            return decision_for(measurement, False, refusal.reason, refusal.detail)
        self._clock.see(measurement.stamp)
        if isinstance(measurement, ImuSample):
            # In capture order, as propagation takes them (a late one goes in its place).
            self._imu.insert(measurement)
            if self._propagation is not None and measurement.stamp < self._propagation.cursor:
                self._propagation.reset()  # it arrived behind the checkpoint
        elif isinstance(measurement, FeatureArray):
            self._waiting.offer(measurement)
        return decision_for(measurement, True, "queued")

    def resume(self, snapshot: EstimatorSnapshot, pending: list[Measurement]) -> None:
        """Start from a recovered estimator: its results and what its reorder lag holds."""
        for measurement in pending:
            self.admit(measurement)
        self.update(snapshot)

    def update(self, snapshot: EstimatorSnapshot) -> None:
        if snapshot.landmarks is None:  # the last snapshot's map, or changes to it
            mapped = self._snapshot.mapped
            if snapshot.changes is not None:
                self.landmarks.apply(snapshot.changes.landmarks, snapshot.changes.removed)
                _apply_mapped(snapshot.changes, mapped)
                self._note(snapshot.changes)
            snapshot = dataclasses.replace(
                snapshot, landmarks=self.landmarks.landmarks, mapped=mapped
            )
        else:
            self._changed = None
            self.landmarks.landmarks = snapshot.landmarks
        motion = snapshot.motion
        if motion is not None and not (self._propagation and self._propagation.carry_on(motion)):
            self._propagation = Propagation(self._imu_params, motion)
        self._snapshot = snapshot
        if snapshot.ais is not None:
            self.ais_targets.merge(snapshot.ais.targets, self.newest_stamp)
            self.identities.of_landmark = dict(snapshot.ais.of_landmark)
            self.identities.suspect = set(snapshot.ais.suspect)
        if snapshot.datum is not None and (
            self.local_frame is None or self.local_frame.datum != snapshot.datum
        ):
            self.local_frame = LocalFrame(snapshot.datum)
            self._changed = None  # every entry's latitude and longitude
        now = self.processed_until
        # Samples stay until the state has moved past them (the last one is held until then).
        self._imu.drop_passed(now)

    def _note(self, changes: MapChanges) -> None:
        if self._changed is not None:
            self._changed.update(changes.landmarks, changes.removed)
            self._changed.update(changes.mapped, changes.unmapped)

    def take_changed(self) -> set[int] | None:
        """The ids of the landmarks new, changed, moved or gone since the last call (tracks
        move between updates too: `tracks`); None: every landmark may have."""
        changed, self._changed = self._changed, set()
        return changed

    @property
    def tracks(self) -> set[int]:
        """The ids of the moving landmarks."""
        return self.landmarks.ids_in(MOVING)

    # ---------------------------------------------------------------- what queries read

    @property
    def updates(self) -> int:
        return -1 if self._snapshot is None else self._snapshot.updates

    def map_version(self) -> tuple:
        """What the map's reply depends on: the estimator's update, the detection frames
        waiting for it, (tracks and AIS stations being predicted to it) the newest capture time
        while there are any, and the AIS reports heard. Equal versions, equal maps."""
        # AIS stations are predicted too.
        tracking = bool(self.tracks) or bool(self.ais_targets.targets)
        waiting = self._waiting.version(self.processed_until)
        heard = None if self._snapshot is None else self._snapshot.status["counts"].get("ais_used")
        return self.updates, waiting, self.newest_stamp if tracking else None, heard

    @property
    def processed_until(self) -> float:
        motion = None if self._snapshot is None else self._snapshot.motion
        return float("-inf") if motion is None else motion.now

    @property
    def newest_stamp(self) -> float:
        return self._clock.watermark

    @property
    def georeferenced(self) -> bool:
        return self._snapshot is not None and self._snapshot.georeferenced

    @property
    def num_keyframes(self) -> int:
        return 0 if self._snapshot is None else self._snapshot.keyframe + 1

    def keyframe_time(self, index: int) -> float:
        """The latest keyframe's stamp (the only keyframe a live pose refers to)."""
        snapshot = self._snapshot
        if snapshot is None or snapshot.keyframe != index:
            raise KeyError(f"keyframe {index} is not the latest")
        return snapshot.keyframe_stamp

    def latest(self) -> PoseEstimate | None:
        motion = None if self._snapshot is None else self._snapshot.motion
        return None if motion is None else motion.latest

    def mapped_landmarks(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        return {} if self._snapshot is None else self._snapshot.mapped

    def predict(self, stamp: float) -> PoseEstimate | None:
        if self._snapshot is None or self._snapshot.motion is None:
            return None
        return self._propagation.predict(self._imu, stamp, self.newest_stamp)

    def live_detections(self) -> list[LiveDetection]:
        """Each detector's newest frame the estimator has not processed, placed on the map."""
        return self._waiting.live(self.processed_until, self._place)

    def _place(self, array: FeatureArray) -> list[LiveDetection]:
        estimate = self.predict(array.stamp)
        if estimate is None or not self._snapshot.initialized:
            return []
        return place_frame(
            self.config, self._frames, self.landmarks, self.mapped_landmarks(), estimate, array
        )

    def status(self) -> dict:
        """The estimator's status as of the snapshot, with this side's newest capture time."""
        status = {} if self._snapshot is None else dict(self._snapshot.status)
        status["watermark"] = known(self.newest_stamp)
        return status
