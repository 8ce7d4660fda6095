"""Landmarks on the thesis's experiments (simulated): one landmark per object, tracks for movers,
association in clutter, pose correction by re-observation, late detections."""

import dataclasses

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from benchmarks.landmark_bench import moored_marina_scenario
from frontends.sim.scoring import (
    LANDMARK_SCENARIOS,
    association_accuracy,
    score_map,
    score_tracks,
)
from frontends.sim.simulator import Simulator
from slam.config import DOCK_CLASSES, EstimatorConfig
from slam.estimator import Estimator
from slam.graph import Graph
from slam.landmarks import STATIC, Landmark
from slam.measurements import FeatureArray
from slam.merging import duplicate_pairs
from tests.factories import (
    errors,
    estimate,
    gps_lost_at,
    simulate,
    with_estimator,
    with_leaving_vessel,
)
from transport.service.configfile import load_vessel
from transport.tools.simulate import load_scenario


def _run(scenario, measurements=None):
    vessel = load_vessel(scenario.vessel)
    run = Simulator(scenario, vessel).run()
    estimator = Estimator(vessel)
    for measurement in measurements(run) if measurements else run.measurements:
        estimator.add(measurement)
    estimator.flush()
    return run, estimator


@pytest.fixture(scope="module")
def runs():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = _run(load_scenario(name))
        return cache[name]

    return get


@pytest.mark.slow
@pytest.mark.parametrize("name", LANDMARK_SCENARIOS)
def test_each_static_object_once_within_3_sigma(runs, name):
    run, estimator = runs(name)
    score = score_map(estimator, run)
    assert score.expected, "the scenario shows the detectors something"
    assert not score.unmatched_landmarks, "no false landmarks"
    assert not score.duplicates, "no object mapped twice"
    assert sorted(score.matched) == sorted(score.expected), "every object seen is mapped"


@pytest.mark.slow
def test_moving_ship_is_a_track_and_leaves_the_pose_alone(runs):
    run, estimator = runs("thesis-moving-ship")
    ship = next(o for o in run.scenario.objects if o.id == "ship")
    tracks = [lm for lm in estimator.landmarks.live() if lm.state == "moving"]
    assert len(tracks) == 1 and tracks[0].object_class == "vessel"
    velocity = tracks[0].track_state[3:5]
    assert np.linalg.norm(velocity - np.array(ship.velocity[:2])) < 0.3
    assert not tracks[0].factor_indices, "a moving object has no factors in the graph"
    without = run.scenario.model_copy(
        update={
            "objects": [o for o in run.scenario.objects if o.id != "ship"],
            "false_detections": [],
        }
    )
    run_without, estimator_without = _run(without)
    assert (
        errors(estimator, run).horizontal_rmse
        <= 1.05 * errors(estimator_without, run_without).horizontal_rmse + 1e-3
    )


@pytest.mark.slow  # 7 s: the thesis's moving-ship run
def test_false_dock_from_ship_stern_never_enters_the_graph(runs):
    run, estimator = runs("thesis-moving-ship")
    false_stamps = {t.stamp for t in run.detection_truth if None in t.object_ids}
    assert false_stamps
    landmarks = {lid for stamp, _, lid in estimator.associations if stamp in false_stamps}
    mapped = estimator.mapped_landmarks()
    classes = [estimator.landmarks.landmarks[i].object_class for i in mapped]
    assert classes.count("dock_u") == 1
    # The stern detection went to a tentative that expired, or to nothing.
    false_index = {
        (t.stamp, i) for t in run.detection_truth for i, o in enumerate(t.object_ids) if o is None
    }
    false_landmarks = {lid for s, i, lid in estimator.associations if (s, i) in false_index}
    assert not (false_landmarks & set(mapped))
    assert landmarks


def _dock_shapes_misread(run):
    """The run's measurements with every third dock detection called the next dock shape,
    less confidently (0.4 against 0.8): what a LiDAR sees of a T from its side."""
    misread, count = [], 0
    for measurement in run.measurements:
        if isinstance(measurement, FeatureArray) and any(
            f.object_class in DOCK_CLASSES for f in measurement.features
        ):
            features = []
            for feature in measurement.features:
                if feature.object_class in DOCK_CLASSES:
                    count += 1
                    wrong = count % 3 == 0
                    shape = DOCK_CLASSES.index(feature.object_class)
                    feature = dataclasses.replace(
                        feature,
                        object_class=DOCK_CLASSES[(shape + wrong) % len(DOCK_CLASSES)],
                        confidence=0.4 if wrong else 0.8,
                    )
                features.append(feature)
            measurement = dataclasses.replace(measurement, features=tuple(features))
        misread.append(measurement)
    return misread


@pytest.mark.slow  # 10 s
def test_a_dock_misread_as_another_shape_is_one_landmark_of_its_voted_shape():
    run, estimator = _run(load_scenario("thesis-three-docks"), _dock_shapes_misread)
    score = score_map(estimator, run)
    docks = {o.id: o.object_class for o in run.scenario.objects if o.object_class in DOCK_CLASSES}
    assert set(docks) <= set(score.matched), "every dock mapped"
    assert not score.duplicates and not score.unmatched_landmarks
    landmarks = estimator.landmarks.landmarks
    for dock, shape in docks.items():
        landmark = landmarks[score.matched[dock]]
        assert landmark.object_class == shape
        assert len(landmark.class_votes) == 2, "both shapes were seen and voted"


@pytest.mark.slow  # 14 s: the 40-buoy field
def test_cluttered_buoys_association_above_99_percent(runs):
    run, estimator = runs("cluttered-buoys")
    accuracy, count = association_accuracy(estimator, run)
    assert count > 5000
    assert accuracy >= 0.99


@pytest.mark.slow
def test_reobservation_corrects_pose_without_gps():
    denied = gps_lost_at(load_scenario("thesis-three-docks"), 40.0)
    run, with_landmarks = _run(denied)
    _, without = _run(
        denied, lambda r: [m for m in r.measurements if not isinstance(m, FeatureArray)]
    )
    final_with = np.linalg.norm(errors(with_landmarks, run).position[-1, :2])
    final_without = np.linalg.norm(errors(without, run).position[-1, :2])
    assert final_without > 1.0, "the outage really hurts without landmarks"
    assert final_with <= final_without / 3


@pytest.mark.slow
def test_late_detection_lands_at_capture_time_and_changes_nothing(runs):
    run, estimator = runs("thesis-atlantis")
    late = run.scenario.late_detections[0]
    stamp = next(
        t.stamp
        for t in run.detection_truth
        if t.detector == late.detector
        and abs(t.stamp - run.scenario.start_time - late.start) < 0.04
    )
    # It arrived after frames captured later than it, yet was used, at its own capture time.
    index = next(
        i
        for i, m in enumerate(run.measurements)
        if isinstance(m, FeatureArray) and m.stamp == stamp
    )
    assert any(m.stamp > stamp for m in run.measurements[:index])
    refused = [d for d in estimator.ledger.decisions if d.stamp == stamp and not d.accepted]
    assert not refused
    assert any(s == stamp and lid >= 0 for s, _, lid in estimator.associations)
    on_time = run.scenario.model_copy(update={"late_detections": []})
    _, estimator_on_time = _run(on_time)
    a, b = estimator.mapped_landmarks(), estimator_on_time.mapped_landmarks()
    assert a.keys() == b.keys()
    assert max(np.linalg.norm(a[k][0] - b[k][0]) for k in a) < 1e-3


@pytest.mark.slow
def test_moored_vessel_that_leaves_becomes_a_track_and_its_factors_go():
    run, estimator = _run(with_leaving_vessel(load_scenario("thesis-manual-L")))
    assert estimator.ledger.counts["landmark_factors_removed"] > 0
    tracks = [
        lm
        for lm in [*estimator.landmarks.live(), *estimator.landmarks.dropped_tracks]
        if lm.state == "moving" and lm.became_moving is not None
    ]
    assert tracks
    assert errors(estimator, run).horizontal_rmse < 0.1


@pytest.mark.slow  # 20 s: 2 pontoons, 20 boats, 3 movers, 212 s of mission
def test_a_marina_maps_every_moored_boat_once_and_tracks_the_movers():
    scenario = moored_marina_scenario(pontoons=2, boats_per_side=5, movers=3)
    config = with_estimator(load_vessel(scenario.vessel), window=120.0)
    run = simulate(scenario, config)
    estimator = estimate(run, config)
    score, tracks = score_map(estimator, run), score_tracks(estimator, run)
    assert len(score.expected) >= 20 and set(score.matched) == set(score.expected)
    assert not score.unmatched_landmarks and not score.duplicates and score.rmse < 0.4
    # Each mover seen is a track, never a static landmark (none is false above), and no
    # moored boat was taken for a mover.
    assert tracks.seen and set(tracks.seen) <= set(tracks.tracked)
    assert not tracks.false_tracks and max(tracks.speed_errors) < 0.5


@pytest.mark.slow
def test_live_detections_show_frames_before_the_graph_takes_them():
    run = Simulator(load_scenario("thesis-three-docks"), load_vessel("nautilus")).run()
    estimator = Estimator(load_vessel("nautilus"))
    seen = {}  # (stamp, index) -> live detection, as a map query during the run saw it
    for measurement in run.measurements:
        estimator.add(measurement)
        if isinstance(measurement, FeatureArray) and estimator.initialized:
            for live in estimator.live_detections():
                assert live.stamp > estimator.status()["processed_until"], "not in the graph yet"
                seen[(live.stamp, live.index)] = live
    estimator.flush()
    assert not estimator.live_detections(), "nothing waits once the buffer is flushed"
    graph_says = {(stamp, index): lid for stamp, index, lid in estimator.associations}
    matched = [(key, live) for key, live in seen.items() if live.landmark is not None]
    assert len(matched) > 200
    agree = sum(graph_says.get(key) == live.landmark for key, live in matched)
    assert agree / len(matched) > 0.97, "the live association is the one the graph makes"
    mapped = estimator.mapped_landmarks()
    within = []
    for _, live in matched:
        if live.landmark in mapped:
            position, covariance = mapped[live.landmark]
            gap = live.position - position
            within.append(gap @ np.linalg.solve(live.covariance + covariance, gap) < 11.34)
    assert len(within) > 200 and np.mean(within) > 0.95, "placed within 3 sigma (chi2, 3 dof)"


def _two_landmarks(offset: float):
    """A pose and two static landmarks, each seen from it once, `offset` m apart (x)."""
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    pose_noise = gtsam.noiseModel.Isotropic.Sigma(6, 0.05)
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), pose_noise))
    values.insert(X(0), gtsam.Pose3())
    seen = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.01, 0.01, 0.2]))  # rad, rad, m
    for j, x in enumerate([10.0, 10.0 + offset]):
        point = np.array([x, 0.0, 0.0])
        graph.add(gtsam.BearingRangeFactor3D(X(0), L(j), gtsam.Unit3(point), x, seen))
        values.insert(L(j), point + 0.05)
    estimator_graph = Graph(EstimatorConfig())
    estimator_graph.update(graph, values)
    estimator_graph.commit(graph, values)
    return estimator_graph, [
        Landmark(j, "buoy", STATIC, 0.0, 0.0, observations=5 - j) for j in range(2)
    ]


def test_two_entries_of_one_buoy_are_merged_and_two_buoys_are_not():
    graph, landmarks = _two_landmarks(0.1)
    pairs = duplicate_pairs(graph, landmarks, 3.0, 0.999, 0.3)
    assert [(kept.id, dropped.id) for kept, dropped in pairs] == [(0, 1)]  # the better observed
    graph, landmarks = _two_landmarks(2.0)
    assert duplicate_pairs(graph, landmarks, 3.0, 0.999, 0.3) == []


@pytest.mark.slow
def test_large_map_associates_by_conservative_estimate_as_well_as_by_joint(runs):
    """Past `joint_marginal_max_landmarks` association skips the joint marginals (a walk down a
    large map's Bayes tree) where the pose is well known; on 29 buoys as close as 2 m, with the
    limit at 10, it associates as the joint does and maps as well."""
    scenario = load_scenario("cluttered-buoys")
    exact_run, exact = runs("cluttered-buoys")
    vessel = load_vessel(scenario.vessel)
    landmarks = vessel.landmarks.model_copy(update={"joint_marginal_max_landmarks": 10})
    large = Estimator(vessel.model_copy(update={"landmarks": landmarks}))
    for measurement in exact_run.measurements:
        large.add(measurement)
    large.flush()
    counts = large.ledger.counts
    assert counts["landmark_offsets_conservative"] > 10 * counts["landmark_offsets_joint"]
    assert exact.ledger.counts["landmark_offsets_conservative"] == 0
    accuracy, count = association_accuracy(large, exact_run)
    assert count > 5000 and accuracy >= 0.99
    score, reference = score_map(large, exact_run), score_map(exact, exact_run)
    assert not score.unmatched_landmarks and not score.duplicates
    assert score.rmse <= 1.1 * reference.rmse + 0.005
