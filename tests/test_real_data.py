"""Real data: the KITTI car log shipped inside the gtsam wheel (IMU 100 Hz, GPS 1 Hz)."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from benchmarks.plain_replay import replay
from slam.config import RelinearizeThresholds
from slam.graph import threshold_vectors
from slam.validation import GPS_OUTLIER, GPS_RESET
from tests.factories import with_estimator
from tests.real_data import (
    CALIBRATED_SIGHTINGS,
    EPOCH,
    HEADING_SIGMAS,
    VictoriaPark,
    gazebo_comparison,
    kitti_comparison,
    replayed,
)
from tests.sensor_sets import SensorSet, run_set

pytestmark = pytest.mark.slow  # three real logs and their plain-GTSAM baselines, 7 s


@pytest.fixture(scope="module")
def kitti_run():
    return kitti_comparison()


@pytest.fixture(scope="module")
def victoria_300():
    """Victoria Park's first 300 steps with the log's noise, and the estimator fed them."""
    park = VictoriaPark.load().first(300)
    return park, replayed(park.config(), park.measurements())[0]


def test_real_imu_gps_log_as_good_as_plain_gtsam(kitti_run):
    """It diverged: 244 of 469 fixes refused in blocks of about 10 s, real-time error 289 m,
    smoothed 33 m. A second of interpolated IMU data at 39 s is what starts it. Plain GTSAM
    iSAM2 on the same IMU model and fixes, without a gate, is the baseline (same process)."""
    _, _, result = kitti_run
    assert result["ours_smoothed"] <= 1.1 * result["plain_smoothed"]  # 0.60 vs 0.82 m
    assert result["ours_online"] <= result["plain_online"]


def test_no_block_of_refusals_outlasts_the_reset_time(kitti_run):
    estimator, config, _ = kitti_run
    refused = sorted(d.stamp for d in estimator.ledger.decisions if d.reason == GPS_OUTLIER)
    resets = [d for d in estimator.ledger.decisions if d.reason == GPS_RESET]
    assert resets and all("reset to the fix" in d.detail for d in resets)
    assert len(refused) < 20  # of 469 (244 before)
    blocks, start = [], None
    for previous, stamp in zip([None, *refused], refused, strict=False):
        if previous is None or stamp - previous > 1.5:
            start = stamp
        blocks.append(stamp - start)
    assert max(blocks) <= config.gps.gate_reset_after + 1.0  # one fix period at 1 Hz
    assert estimator.status()["health"]["gps_rejected_for_s"] == 0.0


def test_gazebo_asv_starts_in_the_first_second_with_the_right_yaw():
    """It started at 5.2 s (waiting for 12 m of course), 40-70% worse than plain GTSAM; started
    at 1 s by a shorter baseline, the yaw ended 52.7 deg wrong. The hull's sideslip factor now
    holds the yaw to the course."""
    _, result = gazebo_comparison()
    assert result["start_s"] <= 1.0 + 1e-6
    assert result["ours_smoothed"] <= 1.1 * result["plain_smoothed"]
    assert abs(result["yaw_deg"]) < 5.0


def test_victoria_park_planar_sightings_without_ids_run_level_and_finite(victoria_300):
    """The 2-D range/bearing log with its tree ids removed: it crashed (`LinAlgError: Singular
    matrix` in association) after rolling the car over. It runs, level and finite."""
    _, estimator = victoria_300
    poses = [pose for _, pose in estimator.trajectory()]
    assert len(poses) > 50 and "poison" not in estimator.ledger.refusals
    assert all(np.isfinite(p.matrix()).all() for p in poses)
    assert max(abs(p.rotation().roll()) + abs(p.rotation().pitch()) for p in poses) < 0.05
    assert max(abs(p.translation()[2]) for p in poses) < 0.5


def test_victoria_park_drift_keeps_the_joint_marginals_on_a_large_map():
    """A car on odometry alone: the pose's uncertainty at a tree outgrows the sighting's, and
    the conservative estimate would count the drift twice. Even with every map counted large
    (`joint_marginal_max_landmarks` 0), association keeps the joint marginals."""
    park = VictoriaPark.load().first(300)
    park.sighting_sigmas, park.heading_sigma = CALIBRATED_SIGHTINGS, HEADING_SIGMAS[1]
    config = park.config()
    landmarks = config.landmarks.model_copy(update={"joint_marginal_max_landmarks": 0})
    estimator, _ = replayed(config.model_copy(update={"landmarks": landmarks}), park.measurements())
    counts = estimator.ledger.counts
    assert counts["landmark_offsets_joint"] > 10 * counts["landmark_offsets_conservative"]
    score = park.association_score(estimator)
    assert score["found"] >= 0.9 * score["seen_twice"] and score["duplicates"] == 0


def _victoria(heading_sigma: float, steps: int = 1000) -> tuple[VictoriaPark, object]:
    park = VictoriaPark.load().first(steps)
    park.sighting_sigmas, park.heading_sigma = CALIBRATED_SIGHTINGS, heading_sigma
    estimator, _ = replayed(park.config(), park.measurements())
    return park, estimator


def test_victoria_park_revisits_say_the_logs_odometry_is_optimistic():
    """With the log's odometry covariance the loops did not close (28 m from the optimum, 34
    duplicate trees) and nothing said why: the revisit NIS in status does."""
    _, estimator = _victoria(0.0)
    health = estimator.ledger.health
    assert health["landmark_revisits"] >= 5  # 9
    assert health["landmark_revisit_nis_per_dof"] > 1.5  # 2.1: the drift is under-stated


@pytest.mark.parametrize("heading_sigma", [0.01, 0.0125, HEADING_SIGMAS[1]])
def test_victoria_park_without_ids_finds_the_known_association_optimum(heading_sigma):
    """Sightings and odometry heading noise calibrated (benchmarks/real_data_bench.py), the
    first 2,000 steps (two returns): the trajectory within 1 m of the known-association batch
    optimum, at least 90% of the trees seen twice found, at most 2% duplicates. With a gate
    alone (no new-object hypothesis in the assignment) it ended 30.5 m from the optimum with
    37 duplicates at 0.015: a tree 6.7 m from a tentative was taken for it, then the returns
    failed. Without the revisit hold (slam/revisits.py) 0.01 and 0.0125 ended 43 m off: each
    return's first sightings fell just outside their gates and were mapped again."""
    park, estimator = _victoria(heading_sigma, steps=2000)
    optimum, _ = park.batch_optimum()
    rms = park.trajectory_rms(estimator, optimum)
    score = park.association_score(estimator)
    assert rms < 1.0  # 0.73 / 0.72 / 0.84 m; the known association's own run at 0.015: 0.65 m
    assert score["found"] >= 0.9 * score["seen_twice"]  # 62-63 of 66
    assert score["duplicates"] <= 0.02 * score["found"]  # 0-1
    assert estimator.ledger.health["landmark_revisit_nis_per_dof"] < 1.5


def test_plain_replay_of_the_factor_tape_ends_at_the_estimators_own_estimate():
    """The benchmarks' "plain GTSAM on the same factors" baseline replays the estimator's
    recorded iSAM2 calls; on a window short enough to marginalize (fresh iSAM2s from summaries)
    it must end exactly where the estimator's iSAM2 did, or it is not the same factors."""
    park = VictoriaPark.load().first(300)
    config = with_estimator(park.config(), window=20.0)
    estimator, _ = replayed(config, park.measurements(), record=True)
    assert estimator.history.first_kept > 0  # the window did marginalize
    assert any(call[0] == "new" for call in estimator.graph.tape)
    ours, plain = estimator.graph.isam.calculateEstimate(), replay(estimator).calculateEstimate()
    keys = ours.keys()
    assert set(plain.keys()) == set(keys)
    newest = estimator.keyframe
    assert plain.atPose3(X(newest)).equals(ours.atPose3(X(newest)), 1e-9)
    assert all(
        np.allclose(plain.atPoint3(key), ours.atPoint3(key), atol=1e-9)
        for key in keys
        if gtsam.Symbol(key).chr() == ord("l")
    )


def test_every_variable_the_estimator_makes_has_its_relinearization_thresholds(
    kitti_run, victoria_300
):
    """iSAM2 looks each variable's per-type threshold up by its key character without a
    default: a character missing from the map, or of another dimension, is undefined behaviour
    in C++. The variables of IMU + GPS (KITTI), odometry + planar sightings (Victoria Park)
    and GPS alone (the virtual IMU's bias) each have theirs, of their own dimension."""
    thresholds = threshold_vectors(RelinearizeThresholds())
    gps_only = SensorSet("gps", ("gps",))
    runs = [kitti_run[0], victoria_300[1], run_set(gps_only)[1]]
    seen = set()
    for estimator in runs:
        delta, keys = (
            estimator.graph.isam.getDelta(),
            estimator.graph.isam.getLinearizationPoint().keys(),
        )
        for key in keys:
            character = chr(gtsam.Symbol(key).chr())
            assert len(thresholds[character]) == len(delta.at(key)), character
            seen.add(character)
    assert seen == set(thresholds)


def test_odometry_alone_gives_the_vessel_its_speed(victoria_300):
    """Odometry and planar sightings, no IMU or GPS: the keyframes' velocity variables were
    held only by a random walk between them, nothing measured them, and every estimate said
    0 m/s while the car drove at 1-3 m/s. Each keyframe's velocity is now the odometry's over
    the interval into it, within the speed of the log's steps there."""
    park, estimator = victoria_300
    errors = []
    for previous, estimate in zip(estimator.filtered, estimator.filtered[1:], strict=False):
        steps = range(
            round((previous.stamp - EPOCH) / park.step), round((estimate.stamp - EPOCH) / park.step)
        )
        travelled = sum(np.hypot(*park.odometry[k][2][:2]) for k in steps)
        speed = travelled / (estimate.stamp - previous.stamp)
        errors.append(abs(np.linalg.norm(estimate.velocity) - speed))
    assert len(errors) > 100
    assert max(errors) < 0.05  # m/s (7 mm/s at most: a keyframe between two steps)
