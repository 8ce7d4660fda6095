"""The daemon's Zenoh-facing process serves the estimator's results from its snapshots
(`slam.live`): what it answers must be what the estimator itself would answer."""

import dataclasses
import pickle

import numpy as np
import pytest
from gtsam.symbol_shorthand import L

from frontends.sim.simulator import Simulator
from slam.estimator import Estimator
from slam.live import MOVED, RESIZED, LiveMap, MapSender, snapshot_of
from slam.measurements import FeatureArray, ImuSample
from tests.factories import with_estimator
from transport.service.configfile import load_vessel
from transport.service.views import (
    EntryCache,
    PublishedLandmarks,
    landmark_entries,
    live_entries,
    map_snapshot,
    obstacles,
)
from transport.tools.simulate import load_scenario
from transport.wire import strict_json

pytestmark = pytest.mark.slow  # real daemon processes


def _bad_copies(measurement):
    """A frame with a NaN position and an IMU sample 5 s late: both refused on intake."""
    if isinstance(measurement, FeatureArray) and measurement.features:
        broken = dataclasses.replace(measurement.features[0], position=np.array([np.nan, 0, 0]))
        yield dataclasses.replace(measurement, features=(broken, *measurement.features[1:]))
    if isinstance(measurement, ImuSample) and int(measurement.stamp * 500) % 5000 == 0:
        yield dataclasses.replace(measurement, stamp=measurement.stamp - 5.0)


def _same(a, b) -> bool:
    """Equal, numbers to within 0.1 mm: the live side preintegrates in pieces (a checkpoint
    carried across the estimator's reports until its next update), and GTSAM's tangent-space
    preintegration is not exactly associative (25 um at most on this run, at a 60 m lever)."""
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float):
        return bool(np.isclose(a, b, rtol=1e-9, atol=1e-4))
    return a == b


def test_live_map_answers_as_the_estimator_would():
    """Fed the same inputs and, after each frame, the estimator's pickled snapshot (as between
    the daemon's processes), the live map takes the same intake decisions and gives the same
    fresh pose, live detections and map as the estimator."""
    config = load_vessel("nautilus")
    run = Simulator(load_scenario("thesis-three-docks"), config).run()
    estimator, live = Estimator(config), LiveMap(config)
    frames = refused = 0
    for measurement in run.measurements[: len(run.measurements) // 2]:
        for bad in _bad_copies(measurement):
            expected, got = estimator.queue(bad), live.admit(bad)
            assert (got.accepted, got.reason) == (expected.accepted, expected.reason)
            refused += not expected.accepted
        expected, got = estimator.add(measurement), live.admit(measurement)
        assert (got.accepted, got.reason) == (expected.accepted, expected.reason)
        if not isinstance(measurement, FeatureArray) or not estimator.initialized:
            continue
        live.update(pickle.loads(pickle.dumps(snapshot_of(estimator))))
        frames += 1
        now = estimator.newest_stamp
        assert live.newest_stamp == now
        for stamp in (now - 0.1, now):  # a frame's capture time and the newest
            a, b = estimator.predict(stamp), live.predict(stamp)
            assert np.allclose(a.position, b.position, atol=1e-4)
            assert np.allclose(a.covariance, b.covariance, atol=1e-12)
        assert _same(live_entries(live), live_entries(estimator))
        if frames % 50 == 0:
            assert _same(landmark_entries(live), landmark_entries(estimator))
            selection = {"radius": "150"}
            assert _same(obstacles(live, selection), obstacles(estimator, selection))
    assert frames > 100 and refused > 100
    assert landmark_entries(live), "the mission maps its docks"
    assert _same(map_snapshot(live), map_snapshot(estimator))


def test_a_live_map_fed_changes_holds_the_map_a_full_copy_gives():
    """The estimator process sends the map as changes (new, moved more than 1 cm, gone): the
    live map they build is the one full copies give, to within that, and far smaller to send;
    the daemon's cache of landmark entries (made again only when one changed) renders it the
    same as it would afresh, and its change messages, comparing only the landmarks the
    snapshots changed, tell a subscriber the map, each landmark within 1 cm."""
    config = load_vessel("nautilus")
    run = Simulator(load_scenario("cluttered-buoys"), config).run()
    estimator, by_changes, by_copies = Estimator(config), LiveMap(config), LiveMap(config)
    sender, sent, cache, frames = MapSender(), {"changes": 0, "copies": 0}, EntryCache(), 0
    published, subscriber = PublishedLandmarks(cache), {}
    for measurement in run.measurements:
        estimator.add(measurement)
        by_changes.admit(measurement)
        by_copies.admit(measurement)
        if not isinstance(measurement, FeatureArray) or not estimator.initialized:
            continue
        frames += 1
        if frames % 2:  # a snapshot every other frame: the changes in between add up
            continue
        changes, copy = (
            pickle.dumps(snapshot_of(estimator, sender)),
            pickle.dumps(snapshot_of(estimator)),
        )
        sent["changes"] += len(changes)
        sent["copies"] += len(copy)
        by_changes.update(pickle.loads(changes))
        by_copies.update(pickle.loads(copy))
        told, removed = published.changes(by_changes, by_changes.take_changed())
        subscriber.update((entry["id"], entry) for entry in told)
        for lid in removed:
            del subscriber[lid]
        if frames % 50 == 0:  # the daemon's entry cache gives what a fresh rendering gives
            fresh = landmark_entries(by_changes)
            assert landmark_entries(by_changes, cache=cache) == fresh
            _assert_told(subscriber, fresh)
    assert published.entries == subscriber and len(subscriber) >= 25
    a, b = by_changes.mapped_landmarks(), by_copies.mapped_landmarks()
    assert len(a) >= 25 and a.keys() == b.keys()
    for lid, (position, covariance) in a.items():
        assert np.linalg.norm(position - b[lid][0]) <= MOVED
        assert abs(np.trace(covariance) - np.trace(b[lid][1])) <= RESIZED * np.trace(b[lid][1])
    assert by_changes.landmarks.landmarks.keys() == by_copies.landmarks.landmarks.keys()
    assert sent["changes"] < 0.5 * sent["copies"]


def _assert_told(subscriber: dict, entries: list[dict]) -> None:
    assert subscriber.keys() == {entry["id"] for entry in entries}
    for entry in entries:
        gap = np.subtract(entry["position"], subscriber[entry["id"]]["position"])
        assert np.linalg.norm(gap) <= 0.01 and entry["state"] == subscriber[entry["id"]]["state"]


def test_mapped_landmarks_made_again_where_an_update_changed_them_are_made_afresh():
    """After each update (marginalizations, merges and landmarks turning into tracks among
    them) the mapped landmarks, made again only where the update changed a landmark's delta,
    its sightings or its marginal, are those made afresh: the static landmarks, each at its
    estimate exactly; and an update makes few of them again."""
    config = with_estimator(load_vessel("nautilus"), window=30.0)
    run = Simulator(load_scenario("cluttered-buoys"), config).run()
    estimator, seen, remade, kept = Estimator(config), -1, 0, 0
    isam_of = lambda: estimator.graph.isam  # noqa: E731 (a restart replaces it)
    for measurement in run.measurements:
        estimator.add(measurement)
        if estimator.updates == seen:
            continue
        seen = estimator.updates
        serial_before = estimator.mapped_changes(-1)[0]
        mapped = estimator.mapped_landmarks()
        serial, changed = estimator.mapped_changes(serial_before)
        static = {lm.id for lm in estimator.landmarks.live() if lm.state == "static"}
        assert mapped.keys() == static
        for lid, (position, _) in mapped.items():
            assert (position == isam_of().calculateEstimatePoint3(L(lid))).all()
        if changed is not None and serial == serial_before + 1:
            remade, kept = remade + len(changed & static), kept + len(static - changed)
    assert estimator.history.first_kept > 0  # the window marginalized keyframes
    assert len(mapped) >= 25 and remade < kept


def test_the_map_sender_sends_what_the_book_changed_and_nothing_else():
    """The sender takes the ids the book changed since its last send: a frame between updates
    sends only the landmarks it changed, a chart without a sighting is sent, and a landmark
    that leaves the book is sent as removed, once."""
    config = load_vessel("nautilus")
    run = Simulator(load_scenario("thesis-three-docks"), config).run()
    estimator, sender = Estimator(config), MapSender()
    for measurement in run.measurements[: len(run.measurements) // 2]:
        estimator.add(measurement)
    book = estimator.landmarks
    everything, _ = sender.everything(estimator)
    assert everything.keys() == book.landmarks.keys() and everything
    quiet = sender.changes(estimator)
    assert not quiet.landmarks and not quiet.removed and not quiet.mapped
    static = next(lm for lm in book.live() if lm.state == "static")
    book.set_charted(static, 123456789)
    assert sender.changes(estimator).landmarks.keys() == {static.id}
    gone = book.new_landmark(static.history[-1])
    assert sender.changes(estimator).landmarks.keys() == {gone.id}
    book.expire(gone.last_seen + 10 * config.landmarks.confirm_window)  # a tentative expires
    removed = sender.changes(estimator).removed
    assert gone.id in removed and static.id not in removed
    assert not sender.changes(estimator).removed


def test_an_equal_map_version_is_an_equal_map_reply():
    """The daemon answers map queries from a reply cached per `LiveMap.map_version`: wherever
    two moments of a run have the same version, their maps are the same to the byte (tracks
    included: a moving ship is predicted to the newest input), and the version does change."""
    config = load_vessel("nautilus")
    run = Simulator(load_scenario("thesis-moving-ship"), config).run()
    estimator, live = Estimator(config), LiveMap(config)
    replies: dict[tuple, str] = {}
    samples, tracked = 0, False
    for number, measurement in enumerate(run.measurements):
        estimator.add(measurement)
        live.admit(measurement)
        if isinstance(measurement, FeatureArray) and estimator.initialized and number % 3 == 0:
            live.update(pickle.loads(pickle.dumps(snapshot_of(estimator))))
        if number % 7 or live.updates < 0:
            continue
        version, reply = live.map_version(), strict_json.dumps(map_snapshot(live))
        assert replies.setdefault(version, reply) == reply
        samples += 1
        tracked |= version[2] is not None
    assert tracked, "the ship became a track, whose prediction moves with the newest input"
    assert 100 < len(replies) < samples  # versions change, and repeat while the map does not
