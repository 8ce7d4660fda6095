"""Real logs shipped inside the gtsam wheel (read at run time with `gtsam.findExampleDataFile`,
never copied here), as asv-slam measurements.

KITTI (`KittiEquivBiasedImu.txt`, `KittiGps_converted.txt`, with its metadata): a car's IMU at
100 Hz and GPS at 1 Hz (local metres, placed here at an arbitrary WGS84 datum), the IMU noise from
the log's own metadata; GPS sigma 0.26 m (variance 0.07), as GTSAM's IMUKittiExampleGPS uses.
"""

from __future__ import annotations

import dataclasses
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, L, V, X

from benchmarks.plain_replay import recording, replay_seconds
from slam.config import DetectorConfig, FrameTransform, RelinearizeThresholds, SlamConfig
from slam.estimator import Estimator
from slam.frames import vessel_frames
from slam.geodesy import Datum, LocalFrame
from slam.measurements import Feature, FeatureArray, GpsFix, ImuSample, Odometry
from slam.sensors.imu import imu_params
from tests.factories import with_sensors
from transport.service.configfile import load_vessel

EPOCH = 1.7e9  # s: KITTI stamps are seconds of a day, placed on a plausible epoch
DATUM = Datum(49.01, 8.42, 110.0)  # Karlsruhe, where KITTI drove
GPS_VARIANCE = 0.07  # m^2


@dataclass
class Kitti:
    imu: np.ndarray  # time, dt, accel xyz, gyro xyz
    gps: np.ndarray  # time, x, y, z (local m)
    metadata: np.ndarray

    @classmethod
    def load(cls) -> Kitti:
        find = gtsam.findExampleDataFile
        return cls(
            np.loadtxt(find("KittiEquivBiasedImu.txt"), skiprows=1),
            np.loadtxt(find("KittiGps_converted.txt"), skiprows=1, delimiter=","),
            np.loadtxt(find("KittiEquivBiasedImu_metadata.txt"), skiprows=1),
        )

    def config(self) -> SlamConfig:
        """A vessel with only the car's IMU and GPS, both at base_link, noise from metadata."""
        base = with_sensors(load_vessel("nautilus"), attitude=False, odometry=False)
        m = self.metadata
        noise = base.imu.noise.model_copy(
            update={
                "accel_noise_density": m[6],
                "gyro_noise_density": m[7],
                "integration_sigma": 1e-6,  # the metadata's 0 (GTSAM accepts it; config does not)
                "accel_bias_random_walk": m[9],
                "gyro_bias_random_walk": m[10],
            }
        )
        origin = FrameTransform()
        vessel = base.vessel.model_copy(
            update={"frames": {"imu_link": origin, "gps_antenna": origin}}
        )
        return base.model_copy(
            update={
                "vessel": vessel,
                "imu": base.imu.model_copy(update={"noise": noise}),
                "detectors": {},
            }
        )

    def measurements(self) -> list:
        frame = LocalFrame(DATUM)
        samples = [
            ImuSample(EPOCH + row[0], "imu_link", row[2:5].copy(), row[5:8].copy())
            for row in self.imu[1:]  # the first row's dt is the log's start, not a sample gap
        ]
        covariance = np.eye(3) * GPS_VARIANCE
        fixes = [
            GpsFix(EPOCH + row[0], "gps_antenna", *frame.to_wgs84(row[1:4]), covariance, 1, 8)
            for row in self.gps
        ]
        return sorted([*samples, *fixes], key=lambda m: m.stamp)

    def plain_inputs(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(imu rows, gps rows, gps sigma) for `plain_isam2`."""
        return self.imu[1:, [0, 2, 3, 4, 5, 6, 7]], self.gps, float(np.sqrt(GPS_VARIANCE))

    def fixes_in(self, frame: LocalFrame) -> tuple[np.ndarray, np.ndarray]:
        """The fixes' stamps and positions in another map frame (the estimator's)."""
        source = LocalFrame(DATUM)
        positions = np.array([frame.to_map(*source.to_wgs84(row[1:4])) for row in self.gps])
        return EPOCH + self.gps[:, 0], positions


def plain_isam2(
    imu: np.ndarray,
    gps: np.ndarray,
    gps_sigma: float,
    config: SlamConfig,
    first_update: int = 20,
    start_yaw: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """GTSAM's own recipe (IMUKittiExampleGPS): a CombinedImuFactor between consecutive fixes, a
    GPSFactor on each, iSAM2, no gate; the first update once `first_update` fixes are in (the
    example's 2 x gps_skip: before it, yaw is not observable). `imu` rows: time, accel xyz,
    gyro xyz (each sample integrated over the time since the one before); `gps` rows: time, x,
    y, z in a local frame, each with `gps_sigma` (m). The positions at the fixes in that frame:
    smoothed at the end, and online (each as first estimated). `start_yaw` (rad, ENU), when
    given, is the first pose's yaw within 0.3 rad (a straight run observes none)."""
    params = imu_params(config, vessel_frames(config))  # the very IMU model asv-slam uses
    isam = gtsam.ISAM2(gtsam.ISAM2Params())
    gps_noise = gtsam.noiseModel.Isotropic.Sigma(3, gps_sigma)
    bias = gtsam.imuBias.ConstantBias()
    rotation = gtsam.Rot3() if start_yaw is None else gtsam.Rot3.Yaw(start_yaw)
    state = gtsam.NavState(gtsam.Pose3(rotation, gps[0, 1:4]), np.zeros(3))
    graph, values = _plain_priors(config, state, bias, gps[0, 1:4], gps_noise, start_yaw)
    steps = np.diff(imu[:, 0], prepend=imu[0, 0])
    cursor = 0
    online = [state.pose().translation()]
    for k in range(1, len(gps)):
        start, end = gps[k - 1, 0], gps[k, 0]
        pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
        while cursor < len(imu) and imu[cursor, 0] <= end:
            if imu[cursor, 0] > start and steps[cursor] > 0:
                pim.integrateMeasurement(imu[cursor, 1:4], imu[cursor, 4:7], steps[cursor])
            cursor += 1
        graph.add(gtsam.CombinedImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k), pim))
        graph.add(gtsam.GPSFactor(X(k), gps[k, 1:4], gps_noise))
        state = pim.predict(state, bias)
        values.insert(X(k), state.pose())
        values.insert(V(k), state.velocity())
        values.insert(B(k), bias)
        if k < first_update:
            online.append(state.pose().translation())
            continue
        isam.update(graph, values)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        state = gtsam.NavState(
            isam.calculateEstimatePose3(X(k)), isam.calculateEstimateVector(V(k))
        )
        bias = isam.calculateEstimateConstantBias(B(k))
        online.append(state.pose().translation())
    estimate = isam.calculateEstimate()
    smoothed = [estimate.atPose3(X(k)).translation() for k in range(len(gps))]
    return np.array(smoothed), np.array(online)


def _plain_priors(config, state, bias, first_fix, gps_noise, start_yaw):
    noise = config.imu.noise
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    # As the example: level, its rotation all but unknown, at the first fix.
    rotation = [1e2] * 3 if start_yaw is None else [0.05, 0.05, 0.3]
    pose_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([*rotation] + [1.0] * 3))
    graph.add(gtsam.PriorFactorPose3(X(0), state.pose(), pose_noise))
    graph.add(gtsam.PriorFactorVector(V(0), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 1e2)))
    sigmas = np.array([noise.initial_accel_bias_sigma] * 3 + [noise.initial_gyro_bias_sigma] * 3)
    graph.add(gtsam.PriorFactorConstantBias(B(0), bias, gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
    graph.add(gtsam.GPSFactor(X(0), first_fix, gps_noise))
    values.insert(X(0), state.pose())
    values.insert(V(0), state.velocity())
    values.insert(B(0), bias)
    return graph, values


def feed(estimator: Estimator, measurements: list) -> float:
    """`measurements` into `estimator`, flushed; the seconds that took."""
    started = time.perf_counter()
    for measurement in measurements:
        estimator.add(measurement)
    estimator.flush()
    return time.perf_counter() - started


def replayed(
    config: SlamConfig, measurements: list, record: bool = False
) -> tuple[Estimator, float]:
    """A new estimator fed `measurements`, and the seconds that took; with `record` its graph
    keeps the tape of its iSAM2 calls (benchmarks/plain_replay.py)."""
    estimator = recording(Estimator(config)) if record else Estimator(config)
    return estimator, feed(estimator, measurements)


def timed(function, *args):
    """`function(*args)` and the seconds it took."""
    started = time.perf_counter()
    result = function(*args)
    return result, time.perf_counter() - started


def kitti_comparison() -> tuple[Estimator, SlamConfig, dict]:
    """asv-slam and plain iSAM2 on the KITTI log: 3-D RMSE against the fixes after asv-slam's
    start, smoothed and online, refusals, start and loop times."""
    kitti = Kitti.load()
    config = kitti.config()
    estimator, ours_seconds = replayed(config, kitti.measurements(), record=True)
    (plain_smoothed, plain_online), plain_seconds = timed(
        plain_isam2, *kitti.plain_inputs(), config
    )
    stamps, fixes = kitti.fixes_in(estimator.local_frame)
    inside = _inside(estimator, stamps)
    local = kitti.gps[:, 1:4]
    refusals = estimator.ledger.refusals
    return (
        estimator,
        config,
        {
            "fixes": len(kitti.gps),
            **_ours(estimator, stamps[inside], fixes[inside]),
            "plain_smoothed": rmse(plain_smoothed[inside], local[inside]),
            "plain_online": rmse(plain_online[inside], local[inside]),
            "refused": refusals.get("gps_outlier", 0),
            "resets": refusals.get("gps_reset", 0),
            "start_s": estimator.keyframe_time(0) - stamps[0],
            "ours_seconds": ours_seconds,
            "same_factors_seconds": replay_seconds(estimator),
            "plain_seconds": plain_seconds,
        },
    )


def gazebo_comparison() -> tuple[Estimator, dict]:
    """asv-slam and plain iSAM2 (started on the first second's course, as asv-slam is) on the
    Gazebo ASV log with synthetic GPS: ATE against the truth at the fixes after asv-slam's
    start, start time, final yaw error, loop times."""
    gazebo = GazeboAsv.load()
    config = gazebo.config()
    estimator, ours_seconds = replayed(config, gazebo.measurements(), record=True)
    imu, gps, sigma = gazebo.plain_inputs()
    course = gps[5, 1:3] - gps[0, 1:3]
    start_yaw = float(np.arctan2(course[1], course[0]))
    (plain, plain_online), plain_seconds = timed(plain_isam2, imu, gps, sigma, config, 5, start_yaw)
    frame = LocalFrame(DATUM)
    truth = np.array([estimator.local_frame.to_map(*frame.to_wgs84(p)) for p in gazebo.truth])
    stamps = EPOCH + gps[:, 0]
    inside = _inside(estimator, stamps)
    at = np.searchsorted(gazebo.rows[:, 0], gps[inside, 0])
    yaw = estimator.trajectory()[-1][1].rotation().yaw()
    error = (yaw - gazebo.true_yaw(len(gazebo.rows) - 1) + np.pi) % (2 * np.pi) - np.pi
    return estimator, {
        **_ours(estimator, stamps[inside], truth[at]),
        "plain_smoothed": rmse(plain[inside], gazebo.truth[at]),
        "plain_online": rmse(plain_online[inside], gazebo.truth[at]),
        "start_s": estimator.keyframe_time(0) - stamps[0],
        "yaw_deg": float(np.degrees(error)),
        "ours_seconds": ours_seconds,
        "same_factors_seconds": replay_seconds(estimator),
        "plain_seconds": plain_seconds,
    }


def _inside(estimator: Estimator, stamps: np.ndarray) -> np.ndarray:
    """The stamps within the estimator's keyframes."""
    return (stamps >= estimator.keyframe_time(0)) & (stamps <= estimator.keyframe_time(-1))


def _ours(estimator: Estimator, stamps: np.ndarray, reference: np.ndarray) -> dict:
    return {
        "ours_smoothed": rmse(positions_at(stamps, estimator.trajectory()), reference),
        "ours_online": rmse(positions_at(stamps, estimator.filtered_trajectory()), reference),
    }


def rmse(estimate: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((estimate - truth) ** 2, axis=1))))


def positions_at(stamps: np.ndarray, trajectory: list) -> np.ndarray:
    """A (stamp, Pose3) trajectory's positions interpolated at `stamps`."""
    keyframes = np.array([s for s, _ in trajectory])
    positions = np.array([p.translation() for _, p in trajectory])
    return np.column_stack([np.interp(stamps, keyframes, positions[:, a]) for a in range(3)])


@dataclass
class GazeboAsv:
    """The Gazebo ASV log (`gazebo_ASV.csv`): a simulated boat's IMU at 100 Hz with its true
    pose and velocity, about 10 s heading west at 2-2.6 m/s. GPS is synthesized from the truth
    at `gps_rate` with `gps_sigma` (seeded), as the real-data issue did."""

    rows: np.ndarray
    gps_rate: float = 5.0
    gps_sigma: float = 0.3  # m, horizontal and vertical
    seed: int = 3

    @classmethod
    def load(cls, **options) -> GazeboAsv:
        path = gtsam.findExampleDataFile("gazebo_ASV.csv")
        return cls(np.genfromtxt(path, delimiter=",", skip_header=1), **options)

    @property
    def stamps(self) -> np.ndarray:
        return EPOCH + self.rows[:, 0]

    @property
    def truth(self) -> np.ndarray:
        return self.rows[:, 7:10]

    def true_yaw(self, index: int) -> float:
        x, y, z, w = self.rows[index, 10:14]
        return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))

    def config(self) -> SlamConfig:
        base = Kitti.config(Kitti(np.zeros((1, 8)), np.zeros((1, 4)), _GAZEBO_IMU_METADATA))
        gps = base.gps.model_copy(update={"use_velocity": False, "use_heading": False})
        # A keyframe on every fix, as plain GTSAM has: the same stamps, compared there.
        keyframes = base.estimator.keyframes.model_copy(
            update={"min_interval": 0.9 / self.gps_rate, "min_distance": 0.0}
        )
        estimator = base.estimator.model_copy(update={"keyframes": keyframes})
        return base.model_copy(update={"gps": gps, "estimator": estimator})

    def noisy_fixes(self) -> np.ndarray:
        """The synthetic fixes: time, x, y, z (the log's frame), every 1/gps_rate s."""
        rng = np.random.default_rng(self.seed)
        rows = self.rows[:: round(1.0 / (self.gps_rate * 0.01))]
        return np.column_stack(
            [rows[:, 0], rows[:, 7:10] + rng.normal(0, self.gps_sigma, (len(rows), 3))]
        )

    def plain_inputs(self) -> tuple[np.ndarray, np.ndarray, float]:
        return self.rows[1:, [0, 4, 5, 6, 1, 2, 3]], self.noisy_fixes(), self.gps_sigma

    def measurements(self) -> list:
        frame = LocalFrame(DATUM)
        rows = self.rows[1:]  # the first row is all zeros: no sample
        samples = [
            ImuSample(EPOCH + row[0], "imu_link", row[4:7].copy(), row[1:4].copy()) for row in rows
        ]
        covariance = np.eye(3) * self.gps_sigma**2
        fixes = [
            GpsFix(EPOCH + t, "gps_antenna", *frame.to_wgs84(np.array(xyz)), covariance, 1, 8)
            for t, *xyz in self.noisy_fixes()
        ]
        return sorted([*samples, *fixes], key=lambda m: m.stamp)


# IMU noise for the Gazebo log: a MEMS grade (0.02 m/s^2 and 1e-3 rad/s per sqrt(Hz)); the log
# carries none, and tighter than its waves (specific force 8.9-9.6 m/s^2 at the start) is wrong.
_GAZEBO_IMU_METADATA = np.array([0, 0, 0, 0, 0, 0, 2e-2, 1e-3, 0, 1e-3, 1e-5, 0.01])


# A sighting's sigmas as measured: the residuals at the known-association optimum of the first
# 1,000 steps have std 0.28 m in range and 0.072 rad in bearing, where the log's variance says
# 0.63 m and 0.2 rad (GTSAM's reading of it).
CALIBRATED_SIGHTINGS = (0.3, 0.075)  # m, rad
# Heading noise added to the log's odometry (rad/sqrt(s)). With the log's alone, plain iSAM2's
# sightings of a tree seen again after more than 10 s have a mean NIS of 7.8 where 2 is
# consistent (19% beyond the 99.9% gate): the drift between visits is larger than the
# covariance says. 0.01 brings the mean to 1.8, 0.015 to 1.0.
HEADING_SIGMAS = (0.01, 0.015)


@dataclass
class VictoriaPark:
    """The Victoria Park log (`victoria_park.txt`): a car's odometry (6,968 steps) and its laser's
    tree sightings (3,640 of 151 trees, x and y in the car's frame) with known association, as
    GTSAM reads it (`gtsam/slam/dataset.cpp`: a sighting's variance v is the range's, v / 10 the
    bearing's). Steps are `step` s apart (the log has no times): 0.2 s makes it 1,394 s."""

    odometry: list[tuple[int, int, np.ndarray, np.ndarray]]  # from, to, (dx, dy, dyaw), 3x3 cov
    sightings: dict[int, list[tuple[int, float, float, float]]]  # pose -> (tree, x, y, variance)
    step: float = 0.2
    # (range m, bearing rad) sigmas of a sighting; None: the log's (from its variance, as GTSAM)
    sighting_sigmas: tuple[float, float] | None = None
    # rad/sqrt(s) of heading noise added to each step's (the log's alone: 0)
    heading_sigma: float = 0.0
    # The plain loop's iSAM2 factorization: on the whole log Cholesky finds the system
    # indeterminate at step 4,816 (GTSAM's IndeterminateLinearSystemException); QR solves it.
    factorization: str = "CHOLESKY"

    @classmethod
    def load(cls) -> VictoriaPark:
        odometry, sightings = [], {}
        for line in Path(gtsam.findExampleDataFile("victoria_park.txt")).read_text().splitlines():
            fields = line.split()
            if fields[0] == "ODOMETRY":
                v = [float(x) for x in fields[6:12]]
                covariance = np.array([[v[0], v[1], v[2]], [v[1], v[3], v[4]], [v[2], v[4], v[5]]])
                motion = np.array([float(x) for x in fields[3:6]])
                odometry.append((int(fields[1]), int(fields[2]), motion, covariance))
            elif fields[0] == "LANDMARK":
                pose, tree = int(fields[1]), int(fields[2])
                x, y, variance = float(fields[3]), float(fields[4]), float(fields[5])
                sightings.setdefault(pose, []).append((tree, x, y, variance))
        return cls(odometry, sightings)

    def poses(self) -> list[int]:
        return [self.odometry[0][0], *[to for _, to, _, _ in self.odometry]]

    def first(self, steps: int) -> VictoriaPark:
        """The log's first `steps` odometry steps and the sightings from their poses."""
        shorter = dataclasses.replace(self, odometry=self.odometry[:steps])
        kept = set(shorter.poses())
        shorter.sightings = {pose: seen for pose, seen in self.sightings.items() if pose in kept}
        return shorter

    def config(self) -> SlamConfig:
        """Wheel odometry and a planar laser detector at base_link; no IMU, AHRS or GPS."""
        base = with_sensors(load_vessel("nautilus"), imu=False, attitude=False, gps=False)
        frames = {"laser": FrameTransform()}
        laser = DetectorConfig(
            frame_id="laser", planar=True, classes=["tree"], movable_classes=[], max_range=100.0
        )
        # A tree is seen a few times, seconds apart: confirm it on two sightings in 20 s; and
        # every sighting frame carries its factors, as the reference graph has them.
        landmarks = base.landmarks.model_copy(
            update={
                "confirm_observations": 2,
                "confirm_window": 20.0,
                "min_travel": 0.0,
                "max_interval": 0.1,
                # Trees closer than a harbor's objects: at 2,000 steps 0.89 m from the optimum
                # against 0.95 m at the default 1e-4 (benchmarks/results/real_data.md).
                "new_object_density": 5e-4,
            }
        )
        # A car on long loops, no GPS outage in a short window: its keyframes and trees may
        # drift 5 cm before iSAM2 relinearizes them: iSAM2 takes half the time, as accurate
        # (benchmarks/results/real_data.md, "Relinearization thresholds").
        thresholds = RelinearizeThresholds(position=0.05, landmark=0.05)
        estimator = base.estimator.model_copy(update={"relinearize_thresholds": thresholds})
        return base.model_copy(
            update={
                "estimator": estimator,
                "landmarks": landmarks,
                "vessel": base.vessel.model_copy(update={"frames": frames}),
                "detectors": {"laser": laser},
            }
        )

    def measurements(self) -> list:
        """The odometry as wheel odometry's twist (each step's motion over its `step` seconds,
        held from the step's start, its covariance the step's over step^2), each sighting frame
        as a planar FeatureArray without the tree ids."""
        out = []
        for k, pose in enumerate(self.poses()):
            if k < len(self.odometry):
                out.append(self._twist(k, self.odometry[k][2], self.step_covariance(k)))
            else:  # the last pose: at rest, so that its sightings have a motion to sit on
                out.append(self._twist(k, np.zeros(3), self.step_covariance(k - 1)))
            if pose in self.sightings:
                out.append(self._frame(k, self.sightings[pose]))
        return out

    def step_covariance(self, k: int) -> np.ndarray:
        """Step k's (dx, dy, dyaw) covariance: the log's, with `heading_sigma` added."""
        return self.odometry[k][3] + np.diag([0.0, 0.0, self.heading_sigma**2 * self.step])

    def _twist(self, k: int, motion: np.ndarray, step_covariance: np.ndarray) -> Odometry:
        # The twist whose exponential over one step is the Pose2 step exactly.
        step = gtsam.Pose3(gtsam.Pose2(*motion))
        xi = gtsam.Pose3.Logmap(step) / self.step  # (rx ry rz x y z) per second
        covariance = np.eye(6) * 1e-6  # (x y z rx ry rz), as ROS orders a twist covariance
        covariance[np.ix_([0, 1, 5], [0, 1, 5])] = step_covariance / self.step**2
        return Odometry(
            EPOCH + k * self.step,
            "odom",
            "base_link",
            linear_velocity=xi[3:],
            angular_velocity=xi[:3],
            twist_covariance=covariance,
        )

    def _frame(self, k: int, sightings) -> FeatureArray:
        features = []
        for _, x, y, variance in sightings:
            distance, bearing = float(np.hypot(x, y)), float(np.arctan2(y, x))
            # (range, bearing) sigmas -> x, y: J = [[cos, -r sin], [sin, r cos]].
            jacobian = np.array(
                [
                    [np.cos(bearing), -distance * np.sin(bearing)],
                    [np.sin(bearing), distance * np.cos(bearing)],
                ]
            )
            planar = jacobian @ np.diag(self._sighting_variances(variance)) @ jacobian.T
            covariance = np.eye(3)
            covariance[:2, :2] = planar
            features.append(Feature("tree", np.array([x, y, 0.0]), covariance))
        return FeatureArray(EPOCH + k * self.step, "laser", "laser", tuple(features), planar=True)

    def _sighting_variances(self, variance: float) -> tuple[float, float]:
        if self.sighting_sigmas is None:
            return variance, variance / 10.0
        return self.sighting_sigmas[0] ** 2, self.sighting_sigmas[1] ** 2

    def tree_of(self) -> dict[tuple[int, int], int]:
        """(step, index in its frame) -> tree id: the known association, for scoring only."""
        out = {}
        for k, pose in enumerate(self.poses()):
            for i, (tree, *_) in enumerate(self.sightings.get(pose, [])):
                out[(k, i)] = tree
        return out

    def association_score(self, estimator) -> dict:
        """Each mapped landmark's tree by majority of the sightings associated with it: trees
        found, duplicates (landmarks of a tree that already has one), purity (sightings on
        their landmark's tree); and the trees seen at all and twice (a tree seen once can
        never be confirmed)."""
        tree_of = self.tree_of()
        votes: dict[int, Counter] = {}
        for stamp, index, landmark in estimator.associations:
            step = round((stamp - EPOCH) / self.step)
            votes.setdefault(landmark, Counter())[tree_of[(step, index)]] += 1
        owners = [votes[lm].most_common(1)[0] for lm in estimator.mapped_landmarks() if lm in votes]
        trees = {tree for tree, _ in owners}
        sightings = Counter(tree for seen in self.sightings.values() for tree, *_ in seen)
        on_owner = sum(count for _, count in owners)
        total = sum(sum(votes[lm].values()) for lm in estimator.mapped_landmarks() if lm in votes)
        return {
            "trees": len(sightings),
            "seen_twice": sum(1 for count in sightings.values() if count >= 2),
            "found": len(trees),
            "mapped": len(owners),
            "duplicates": len(owners) - len(trees),
            "purity": on_owner / max(total, 1),
        }

    def trajectory_rms(self, estimator, optimum: np.ndarray) -> float:
        """Horizontal RMS (m) of the estimator's smoothed keyframes from `optimum`'s poses
        (`batch_optimum`) at the same steps."""
        trajectory = estimator.trajectory()
        index = np.round((np.array([s for s, _ in trajectory]) - EPOCH) / self.step).astype(int)
        ours = np.array([pose.translation()[:2] for _, pose in trajectory])
        return float(np.sqrt(np.mean(np.sum((ours - optimum[index]) ** 2, axis=1))))

    def give_known_association(self, estimator) -> None:
        """A control, not a mode: the estimator's association replaced by the log's tree ids
        (a sighting goes to its tree's landmark once that exists), everything else unchanged."""
        book, tree_of, landmark_of = estimator.landmarks, self.tree_of(), {}
        create = book.new_landmark

        def tree(observation) -> int:
            return tree_of[(round((observation.stamp - EPOCH) / self.step), observation.index)]

        def associate(observations, _estimates):
            ids = [landmark_of.get(tree(o)) for o in observations]
            return [i if i in book.landmarks else None for i in ids]

        def new_landmark(observation, *args):
            landmark = create(observation, *args)
            landmark_of[tree(observation)] = landmark.id
            return landmark

        book.associate, book.new_landmark = associate, new_landmark

    def plain_isam2(self) -> np.ndarray:
        """GTSAM's own loop with the known association: a Pose2 per step, its BetweenFactorPose2
        and BearingRangeFactor2Ds, one iSAM2 update per step. Each pose's x, y at the end."""
        _, estimate = self._plain_loop()
        return self._positions(estimate)

    def _plain_loop(self) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        """The plain iSAM2 loop: every factor it was given, and its final estimate."""
        params = gtsam.ISAM2Params()
        params.setFactorization(self.factorization)
        isam = gtsam.ISAM2(params)
        graph, values = self._pose2_start()
        every = gtsam.NonlinearFactorGraph()
        pose, known = gtsam.Pose2(), set()
        for k, (_, to, motion, _) in enumerate(self.odometry, start=1):
            noise = gtsam.noiseModel.Gaussian.Covariance(self.step_covariance(k - 1))
            graph.add(gtsam.BetweenFactorPose2(X(k - 1), X(k), gtsam.Pose2(*motion), noise))
            pose = pose.compose(gtsam.Pose2(*motion))
            values.insert(X(k), pose)
            for factor, tree, x, y in self._sighting_factors(k, self.sightings.get(to, [])):
                graph.add(factor)
                if tree not in known:
                    known.add(tree)
                    values.insert(L(tree), pose.transformFrom(np.array([x, y])))
            isam.update(graph, values)
            every.push_back(graph)
            graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
            pose = isam.calculateEstimatePose2(X(k))
        return every, isam.calculateEstimate()

    def _positions(self, values: gtsam.Values) -> np.ndarray:
        return np.array(
            [
                [values.atPose2(X(k)).x(), values.atPose2(X(k)).y()]
                for k in range(len(self.odometry) + 1)
            ]
        )

    def _pose2_start(self):
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        graph.add(
            gtsam.PriorFactorPose2(X(0), gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 1e-3))
        )
        values.insert(X(0), gtsam.Pose2())
        return graph, values

    def _sighting_factors(self, k: int, sightings):
        for tree, x, y, variance in sightings:
            range_variance, bearing_variance = self._sighting_variances(variance)
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.sqrt([bearing_variance, range_variance]))
            bearing = gtsam.Rot2(np.arctan2(y, x))
            factor = gtsam.BearingRangeFactor2D(
                X(k), L(tree), bearing, float(np.hypot(x, y)), noise
            )
            yield factor, tree, x, y

    def batch_optimum(self) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        """Levenberg-Marquardt on the Pose2 graph with the known association (GTSAM's factors:
        BetweenFactorPose2, BearingRangeFactor2D), started from plain iSAM2's estimate: from
        dead reckoning it stops in a local minimum on a long run (2,000 steps, heading noise
        added: graph error 22,154 against 293). Each pose's x, y in the odometry's frame, and
        each tree's."""
        graph, start = self._plain_loop()
        result = gtsam.LevenbergMarquardtOptimizer(graph, start).optimize()
        trees = {t for s in self.sightings.values() for t, *_ in s}
        return self._positions(result), {tree: result.atPoint2(L(tree)) for tree in trees}
