"""Revisits decided together (slam/revisits.py): a constellation of old landmarks seen through a
drift that puts each just outside its gate is recognised by its sightings jointly; the same
sightings against a map shifted by one spacing, or of one landmark alone, are not; and a
sighting's covariance relative to a later pose counts only what dead reckoning added."""

import numpy as np
import pytest
from scipy.stats import chi2

from slam.frames import pose_part, skew
from slam.landmarks import Observation, relative_covariance
from slam.revisits import MappedPoint, RevisitHold

SPACING = 12.0  # m, a buoy field's
SENSOR = np.diag([0.3**2, 0.3**2, 1.0])  # m^2: a planar sighting, its height unseen
GAINED = np.diag([0.05, 0.05, 0.0, 0.0, 0.0, 2e-4])  # dead reckoning's per frame (x y z rx ry rz)
GATE = chi2.ppf(0.999, 3)  # the association's, on one sighting
REACH = chi2.ppf(1 - 1e-6, 2)  # the hold's candidates: FeatureSensor._within_reach


def _carried(displacement: np.ndarray) -> np.ndarray:
    carried = np.eye(6)
    carried[:3, 3:] = -skew(displacement)
    return carried


def _return(drift=(4.5, -4.5, 0.04), frames: int = 3, seed: int = 4):
    """A vessel driving east past a row of landmarks, its pose estimate off by `drift` (m, m,
    rad), with the pose covariance of a long dead-reckoned leg growing frame by frame: each
    frame's sightings (one per landmark within 20 m), placed from the drifted pose."""
    rng = np.random.default_rng(seed)
    landmarks = {k: np.array([SPACING * k, 10.0]) for k in range(6)}
    covariance = np.diag([1.2**2, 1.2**2, 0.01, 1e-4, 1e-4, 0.035**2])
    dx, dy, dyaw = drift
    turn = np.array([[np.cos(dyaw), -np.sin(dyaw)], [np.sin(dyaw), np.cos(dyaw)]])
    out, vessel = [], np.array([20.0, 0.0])
    for frame in range(frames):
        if frame:
            covariance = _carried(np.array([2.0, 0.0, 0.0])) @ covariance
            covariance = covariance @ _carried(np.array([2.0, 0.0, 0.0])).T + GAINED
            vessel = vessel + np.array([2.0, 0.0])
        origin = np.array([vessel[0] + dx, vessel[1] + dy, 0.0])
        sightings = []
        for landmark_id, truth in landmarks.items():
            lever = turn @ (truth - vessel) + rng.normal(0.0, 0.3, 2)
            if np.hypot(*(truth - vessel)) > 20.0:
                continue
            position = origin + np.array([*lever, 0.0])
            seen = Observation(
                stamp=float(frame),
                position=position,
                covariance=SENSOR + pose_part(position - origin, covariance),
                sensor_covariance=SENSOR,
                body_position=np.array([*lever, 0.0]),
                body_covariance=SENSOR,
                object_class="buoy",
                origin=origin,
                pose_covariance=covariance.copy(),
            )
            sightings.append((seen, landmark_id))
        out.append(sightings)
    mapped = {k: MappedPoint(xy, np.eye(2) * 0.1**2) for k, xy in landmarks.items()}
    return out, mapped


def _reach(seen: Observation, mapped) -> tuple[int, ...]:
    """The landmarks a sighting may be, as the estimator picks them (the pose's whole
    uncertainty counted)."""
    out = []
    for landmark_id, point in mapped.items():
        offset = seen.position[:2] - point.position
        covariance = seen.covariance[:2, :2] + point.covariance
        if offset @ np.linalg.solve(covariance, offset) <= REACH:
            out.append(landmark_id)
    return tuple(out)


def _decided(frames, mapped, hold: RevisitHold | None = None) -> dict[int, int]:
    """The hold fed frame by frame; its decisions as (frame, the sighting's true landmark) ->
    the landmark decided."""
    hold = hold or RevisitHold(window=5.0, min_sightings=3, probability=0.999)
    decided = {}
    for frame, sightings in enumerate(frames):
        pairs = hold.decide([(seen, _reach(seen, mapped)) for seen, _ in sightings], mapped)
        decided.update({(frame, sightings[k][1]): lid for k, lid in pairs.items()})
    return decided


def _individual(seen: Observation, point: MappedPoint) -> float:
    offset = seen.position[:2] - point.position
    return offset @ np.linalg.solve(seen.covariance[:2, :2] + point.covariance, offset)


def test_a_drifted_return_is_recognised_by_its_sightings_together():
    frames, mapped = _return()
    alone = [_individual(seen, mapped[truth]) for sightings in frames for seen, truth in sightings]
    # The premise: alone, most are outside their gate and none is well inside it.
    assert sum(d > GATE for d in alone) >= 2 * len(alone) / 3
    assert min(alone) > chi2.ppf(0.99, 3)
    decided = _decided(frames, mapped)
    assert len(decided) >= 2
    assert all(truth == landmark for (_, truth), landmark in decided.items())


def test_a_constellation_no_single_correction_fits_matches_nothing():
    """The row mapped 25% longer than it is: each sighting is still within reach of its
    landmark, but the offsets grow along the row, and no one drift of the pose explains them."""
    frames, mapped = _return()
    stretched = {k: MappedPoint(p.position * [1.25, 1.0], p.covariance) for k, p in mapped.items()}
    assert all(_reach(seen, stretched) for sightings in frames for seen, _ in sightings[:2])
    assert _decided(frames, stretched) == {}


def test_one_landmark_alone_decides_nothing():
    """Three sightings of one landmark cannot tell a heading error from a neighbour."""
    frames, mapped = _return(frames=3)
    alone = [[(seen, truth) for seen, truth in sightings if truth == 2] for sightings in frames]
    assert all(alone)
    assert _decided(alone, mapped) == {}


def test_a_search_past_its_budget_decides_nothing_and_says_so():
    frames, mapped = _return()
    hold = RevisitHold(window=5.0, min_sightings=3, probability=0.999, max_nodes=5)
    assert _decided(frames, mapped, hold) == {}
    assert hold.cut


def test_relative_covariance_counts_only_what_dead_reckoning_added():
    frames, _ = _return(frames=2)
    then = next(seen for seen, truth in frames[0] if truth == 2)
    now = next(seen for seen, truth in frames[1] if truth == 2)
    expected = then.sensor_covariance + pose_part(now.position - now.origin, GAINED)
    assert relative_covariance(then, now) == pytest.approx(expected, abs=1e-9)
    # A fix between them shrank the pose's uncertainty: how much they share is unknown.
    corrected = Observation(**{**now.__dict__, "pose_covariance": then.pose_covariance * 0.2})
    assert relative_covariance(then, corrected) is None
