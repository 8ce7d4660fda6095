"""Any mix of inputs works; a gtsam failure is contained."""

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L

from frontends.sim.scenario import OdometrySim
from slam.estimator import Estimator
from slam.evaluation import interpolate_poses
from slam.measurements import Attitude, Odometry
from slam.sensors.attitude import AttitudeSensor
from slam.validation import OPTIMIZER_FAILURE, SENSOR_FAILURE
from tests.factories import errors, estimate, scenario, simulate, vessel


def _odometry_scenario(**overrides):
    return scenario(odometry=OdometrySim(enabled=True), **overrides)


def test_odometry_alone():
    config = vessel().model_copy(deep=True)
    for section in (config.imu, config.gps, config.attitude):
        section.enabled = False
    run = simulate(_odometry_scenario(gps={"enabled": False}, attitude={"enabled": False}), config)
    estimator = Estimator(config)
    for measurement in run.measurements:
        estimator.add(measurement)  # IMU samples are refused: the sensor is disabled
    estimator.flush()
    assert estimator.status()["mode"] == "odometry"
    assert not estimator.status()["georeferenced"]
    trajectory = estimator.trajectory()
    stamps = np.array([s for s, _ in trajectory])
    truth_positions, truth_rotations = interpolate_poses(run.truth_times, run.truth_poses, stamps)
    # The map starts at the first pose: compare in that frame.
    start = gtsam.Pose3(gtsam.Rot3(truth_rotations[0].as_matrix()), truth_positions[0])
    aligned = start.compose(trajectory[0][1].inverse())
    final = aligned.compose(trajectory[-1][1]).translation()
    travelled = np.sum(np.linalg.norm(np.diff(truth_positions, axis=0), axis=1))
    assert np.linalg.norm(final - truth_positions[-1]) < 0.03 * travelled


def test_odometry_gps_imu_mix():
    run = simulate(_odometry_scenario())
    estimator = estimate(run)
    assert estimator.status()["mode"] == "attitude+gps+imu+odometry"
    assert errors(estimator, run).horizontal_rmse < 0.5


class _FaultyAttitude(AttitudeSensor):
    """Adds, once, a factor on two landmarks nothing else constrains: a real IndeterminateSystem.
    Plugged in through the sensor interface, as any sensor module is."""

    injected = False

    def keyframe_factors(self, keyframe, context):
        super().keyframe_factors(keyframe, context)
        if keyframe.index == 20 and not self.injected:
            self.injected = True
            noise = gtsam.noiseModel.Isotropic.Sigma(3, 1.0)
            keyframe.factors.add(gtsam.BetweenFactorPoint3(L(0), L(1), np.zeros(3), noise))
            keyframe.values.insert(L(0), np.zeros(3))
            keyframe.values.insert(L(1), np.ones(3))


def _run_with_attitude(sensor_class):
    """A short run whose attitude sensor is `sensor_class` (plugged in as any sensor is)."""
    run = simulate(scenario(legs=scenario().legs[:2]))
    estimator = Estimator(vessel())
    faulty = sensor_class(estimator.config, estimator.frames, estimator.graph)
    estimator.sensors[Attitude] = faulty
    for measurement in run.measurements:
        estimator.add(measurement)
    estimator.flush()
    return run, estimator, faulty


def test_gtsam_failure_is_refused_and_estimator_goes_on():
    run, estimator, faulty = _run_with_attitude(_FaultyAttitude)
    failures = [d for d in estimator.ledger.decisions if d.reason == OPTIMIZER_FAILURE]
    assert faulty.injected
    assert len(failures) == 1 and "Indeterminate" in failures[0].detail
    assert failures[0].key is None  # no one input's fault: reported as the estimator's
    assert estimator.num_keyframes > 50
    assert errors(estimator, run).horizontal_rmse < 0.5


class _AttitudeThatFailsAfterAnUpdate(AttitudeSensor):
    """Raises once after iSAM2 took a keyframe's update (a sensor's bug, not gtsam's)."""

    failed = False

    def keyframe_done(self, stamp, bias):
        if not self.failed and self.graph.updates == 20:
            self.failed = True
            raise ValueError("a bug in keyframe_done")
        super().keyframe_done(stamp, bias)


def test_a_sensor_failing_after_the_update_is_reported_and_the_estimator_goes_on():
    """Taken for poison, it used to be rolled back with that keyframe's variables left in the
    rebuilt graph: every later keyframe failed ('key already exists'), the run stalled."""
    run, estimator, faulty = _run_with_attitude(_AttitudeThatFailsAfterAnUpdate)
    assert faulty.failed and estimator.ledger.refusals.get(SENSOR_FAILURE) == 1
    assert "poison" not in estimator.ledger.refusals
    assert estimator.ledger.counts.get("optimizer_failures", 0) == 0
    assert estimator.num_keyframes > 50
    assert errors(estimator, run).horizontal_rmse < 0.5


def _as_pose_odometry(run):
    """An EKF-style odometry: the noisy twists integrated into poses in `odom`, covariance
    growing with each step, as a wheel/Doppler EKF would publish them."""
    pose, covariance, previous, out = gtsam.Pose3(), np.zeros((6, 6)), None, []
    for m in run.measurements:
        if not isinstance(m, Odometry):
            out.append(m)
            continue
        if previous is not None:
            dt = m.stamp - previous.stamp
            xi = np.concatenate([previous.angular_velocity, previous.linear_velocity]) * dt
            pose = pose.compose(gtsam.Pose3.Expmap(xi))
            covariance = covariance + previous.twist_covariance * dt * dt
        previous = m
        q = pose.rotation().toQuaternion()
        out.append(
            Odometry(
                m.stamp,
                m.frame_id,
                m.child_frame_id,
                pose.translation(),
                np.array([q.x(), q.y(), q.z(), q.w()]),
                covariance + np.eye(6) * 1e-9,
            )
        )
    run.measurements = out
    return run


def test_pose_odometry_from_an_ekf():
    config = vessel().model_copy(deep=True)
    for section in (config.imu, config.gps, config.attitude):
        section.enabled = False
    twist_run = simulate(
        _odometry_scenario(gps={"enabled": False}, attitude={"enabled": False}), config
    )
    twist_final = Estimator(config)
    for measurement in twist_run.measurements:
        twist_final.add(measurement)
    twist_final.flush()
    pose_run = _as_pose_odometry(twist_run)
    estimator = Estimator(config)
    for measurement in pose_run.measurements:
        estimator.add(measurement)
    estimator.flush()
    assert estimator.status()["mode"] == "odometry"
    # Same underlying motion, so the same relative trajectory within centimetres.
    a = twist_final.trajectory()[-1][1].translation()
    b = estimator.trajectory()[-1][1].translation()
    assert np.linalg.norm(a - b) < 0.1


def test_pose_odometry_at_1_hz_is_no_dropout():
    """An EKF publishing its pose once a second: each 1 s gap was a dropout (the twist's 0.5 s
    limit), the motion across it left to the fallback model; the next pose still carries it."""
    config = vessel().model_copy(deep=True)
    for section in (config.imu, config.gps, config.attitude):
        section.enabled = False
    run = simulate(_odometry_scenario(gps={"enabled": False}, attitude={"enabled": False}), config)
    full = _as_pose_odometry(run)
    estimates = []
    for keep in (1, 10):  # every message (10 Hz), every tenth
        odometry = [m for m in full.measurements if isinstance(m, Odometry)][::keep]
        estimator = Estimator(config)
        for measurement in odometry:
            estimator.add(measurement)
        estimator.flush()
        assert estimator.ledger.inputs_used["odometry"] >= len(odometry) - 1  # the first: start
        estimates.append(estimator.trajectory()[-1][1].translation())
    # 0.81 m apart after 67 m (the keyframes sit 1 s apart); with each gap a dropout: 66.9 m.
    assert np.linalg.norm(estimates[0] - estimates[1]) < 1.5


def test_decisions_kept_are_bounded_and_counts_are_whole():
    """A day at 10 Hz GPS is 864,000 decisions: the estimator keeps the newest
    `history_kept`, counts them all, and hands out those since any point still kept."""
    config = vessel()
    config = config.model_copy(
        update={"estimator": config.estimator.model_copy(update={"history_kept": 50})}
    )
    estimator = Estimator(config)
    run = simulate(scenario(legs=scenario().legs[:2]))
    for measurement in run.measurements:
        estimator.add(measurement)
    estimator.flush()
    ledger = estimator.ledger
    used = ledger.counts["gps_used"]
    assert used > 200 and ledger.decided >= used and len(ledger.decisions) == 50
    newest = ledger.since(ledger.decided - 10)
    assert newest == list(ledger.decisions)[-10:]
    assert ledger.since(0) == list(ledger.decisions)  # the forgotten ones are gone
