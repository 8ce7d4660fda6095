"""The bounded graph (slam.window): keyframes past the window are marginalized into a summary
that keeps what they said about the landmarks and the oldest kept state."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from frontends.sim.scoring import association_accuracy, score_map
from frontends.sim.simulator import Simulator
from slam.estimator import Estimator
from slam.measurements import FeatureArray
from slam.placement import PoseEstimate
from slam.window import OnlineEstimates, is_landmark, summarize
from tests.factories import errors, gps_lost_at, with_estimator, with_leaving_vessel
from transport.service.configfile import load_vessel
from transport.tools.simulate import load_scenario

STEP = gtsam.Pose3(gtsam.Rot3.Yaw(0.1), np.array([1.0, 0.0, 0.0]))
BUOY = np.array([2.0, 3.0, 0.5])


def _chain(poses: int, old: int) -> tuple[gtsam.NonlinearFactorGraph, gtsam.NonlinearFactorGraph]:
    """A pose chain from a prior, each pose seeing one buoy: the factors touching the first
    `old` poses, and the rest."""
    noise = gtsam.noiseModel.Isotropic.Sigma(6, 0.1)
    sighting = gtsam.noiseModel.Isotropic.Sigma(3, 0.05)
    touching, rest = gtsam.NonlinearFactorGraph(), gtsam.NonlinearFactorGraph()
    touching.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), noise))
    pose = gtsam.Pose3()
    for k in range(poses):
        if k:
            (touching if k <= old else rest).add(
                gtsam.BetweenFactorPose3(X(k - 1), X(k), STEP, noise)
            )
            pose = pose.compose(STEP)
        seen = gtsam.BearingRangeFactor3D(
            X(k), L(0), pose.bearing(BUOY), pose.range(BUOY), sighting
        )
        (touching if k < old else rest).add(seen)
    return touching, rest


def _optimum(factors: gtsam.NonlinearFactorGraph, poses: int) -> gtsam.Values:
    guess, pose = gtsam.Values(), gtsam.Pose3()
    for k in range(poses):
        guess.insert(X(k), pose.retract(np.full(6, 0.01)))
        pose = pose.compose(STEP)
    guess.insert(L(0), BUOY + 0.1)
    return gtsam.LevenbergMarquardtOptimizer(factors, guess).optimize()


def test_summary_keeps_the_marginals_of_what_it_replaces():
    touching, _ = _chain(poses=4, old=3)
    optimum = _optimum(touching, 4)
    summary = summarize(touching, [X(0), X(1), X(2)], optimum, is_landmark)
    assert summary.keys == [[X(3)], [L(0)]], "one block for the kept pose, one per landmark"
    replaced = gtsam.Marginals(touching, optimum)
    kept = gtsam.Marginals(summary.factors, optimum)
    for key in (X(3), L(0)):
        np.testing.assert_allclose(
            kept.marginalCovariance(key), replaced.marginalCovariance(key), atol=1e-8
        )
    # Its mean is theirs: at their optimum its own error is zero.
    assert summary.factors.error(optimum) < 1e-12


def _windowed(window: float | None):
    return with_estimator(load_vessel("nautilus"), window=window)


def _estimate(run, config, keep=lambda m: True) -> Estimator:
    estimator = Estimator(config)
    for measurement in run.measurements:
        if keep(measurement):
            estimator.add(measurement)
    estimator.flush()
    return estimator


def _keyframes_in_graph(estimator: Estimator) -> int:
    keys = estimator.graph.isam.calculateEstimate().keys()
    return sum(1 for key in keys if gtsam.Symbol(key).chr() == ord("x"))


@pytest.mark.slow
def test_landmarks_past_the_window_still_associate_and_correct_the_pose():
    """GPS lost at 40 s of a 170 s run among three docks, a 20 s window: the docks seen before
    the outage are in the graph only through the summary, and still hold the vessel."""
    scenario = load_scenario("thesis-three-docks")
    run = Simulator(gps_lost_at(scenario, 40.0), load_vessel("nautilus")).run()
    bounded = _estimate(run, _windowed(20.0))
    blind = _estimate(run, _windowed(20.0), lambda m: not isinstance(m, FeatureArray))
    assert bounded.history.first_kept > 0.8 * bounded.num_keyframes, "most were marginalized"
    keyframes_per_second = bounded.num_keyframes / scenario.duration
    assert _keyframes_in_graph(bounded) <= 1.25 * 20.0 * keyframes_per_second * 1.5
    assert len(bounded.trajectory()) == bounded.num_keyframes, "the full trajectory is served"
    score = score_map(bounded, run)
    assert sorted(score.matched) == sorted(score.expected) and not score.duplicates
    accuracy, count = association_accuracy(bounded, run)
    assert count > 3000 and accuracy >= 0.99
    final = np.linalg.norm(errors(bounded, run).position[-1, :2])
    final_blind = np.linalg.norm(errors(blind, run).position[-1, :2])
    assert final_blind > 1.0, "the outage really hurts without landmarks"
    assert final <= final_blind / 3


@pytest.mark.slow
def test_a_map_query_after_the_window_moved_takes_no_landmark_marginal_again():
    """A large map's query (past `joint_marginal_max_landmarks`) answers each landmark with the
    marginal taken just after its newest factor. Marginalizing the poses that saw it moves
    their information into the summary, not out of the landmark: the query after the window
    moved takes no marginal again (each cost up to a second on a 1,000-buoy survey), and no
    landmark's covariance grows (information only grows)."""
    config = _windowed(20.0)
    large = config.landmarks.model_copy(update={"joint_marginal_max_landmarks": 0})
    estimator = Estimator(config.model_copy(update={"landmarks": large}))
    run = Simulator(load_scenario("thesis-three-docks"), load_vessel("nautilus")).run()
    taken, marginal = [], estimator.graph.marginal_covariance
    estimator.graph.marginal_covariance = lambda key: taken.append(key) or marginal(key)
    kept, queried, answered = 0, 0, {}
    for measurement in run.measurements:
        estimator.add(measurement)
        if estimator.history.first_kept == kept:
            answered = {lid: cov for lid, (_, cov) in estimator.mapped_landmarks().items()}
            continue
        kept, before = estimator.history.first_kept, len(taken)
        mapped = estimator.mapped_landmarks()
        assert len(taken) == before, "a query after the marginalization took marginals"
        for lid in mapped.keys() & answered.keys():
            assert np.trace(mapped[lid][1]) <= np.trace(answered[lid]) * (1 + 1e-6)
        queried += bool(mapped.keys() & answered.keys())
    assert queried > 10, "queries after many marginalizations, with landmarks mapped"


@pytest.mark.slow
def test_mapped_vessel_that_leaves_after_its_sightings_were_summarized_becomes_a_track():
    """Its first sightings are in the summary by the time it moves: their prior goes too."""
    scenario = with_leaving_vessel(load_scenario("thesis-manual-L"))
    run = Simulator(scenario, load_vessel("nautilus")).run()
    estimator = _estimate(run, _windowed(10.0))
    assert estimator.history.first_kept > 0
    assert estimator.ledger.counts["landmark_factors_removed"] > 0
    moved = [
        lm
        for lm in [*estimator.landmarks.live(), *estimator.landmarks.dropped_tracks]
        if lm.state == "moving" and lm.became_moving is not None
    ]
    assert moved and all(not lm.factor_indices for lm in moved)
    assert errors(estimator, run).horizontal_rmse < 0.1


def _estimates(count: int, seed: int = 0) -> list[PoseEstimate]:
    rng = np.random.default_rng(seed)
    estimates = []
    for k in range(count):
        spread = rng.normal(size=(6, 6))
        rotation = gtsam.Rot3.RzRyRx(*rng.uniform(-np.pi, np.pi, 3))
        pose = gtsam.Pose3(rotation, rng.normal(size=3) * 5000.0)  # km from the datum
        estimates.append(PoseEstimate(1.7e9 + k, pose, rng.normal(size=3), spread @ spread.T, k))
    return estimates


def test_online_estimates_packed_keep_poses_exactly_and_covariances_to_float32():
    log, estimates = OnlineEstimates(recent=4), _estimates(23)
    for estimate in estimates:
        log.append(estimate)
    assert len(log) == 23 and log[-1] is estimates[-1]
    for kept, original in zip(log, estimates, strict=True):
        assert (kept.stamp, kept.keyframe) == (original.stamp, original.keyframe)
        assert kept.pose.equals(original.pose, 1e-7)
        np.testing.assert_allclose(kept.velocity, original.velocity)
        np.testing.assert_allclose(kept.covariance, original.covariance, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(kept.covariance, kept.covariance.T)
    log.truncate(10)  # a roll-back into the packed part
    assert [p.keyframe for p in log] == list(range(10))
    assert log.pop().keyframe == 9 and log[-1].keyframe == 8
