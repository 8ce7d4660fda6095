"""Real logs shipped inside the gtsam wheel (read at run time with `gtsam.findExampleDataFile`,
never copied here), as asv-slam measurements.

KITTI (`KittiEquivBiasedImu.txt`, `KittiGps_converted.txt`, with its metadata): a car's IMU at
100 Hz and GPS at 1 Hz (local metres, placed here at an arbitrary WGS84 datum), the IMU noise from
the log's own metadata; GPS sigma 0.26 m (variance 0.07), as GTSAM's IMUKittiExampleGPS uses.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, L, V, X

from slam.config import DetectorConfig, FrameTransform, SlamConfig
from slam.frames import vessel_frames
from slam.geodesy import Datum, LocalFrame
from slam.measurements import Feature, FeatureArray, GpsFix, ImuSample, Odometry
from slam.sensors.imu import imu_params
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
        base = load_vessel("nautilus")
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
        off = {"enabled": False}
        return base.model_copy(
            update={
                "vessel": vessel,
                "imu": base.imu.model_copy(update={"noise": noise}),
                "attitude": base.attitude.model_copy(update=off),
                "odometry": base.odometry.model_copy(update=off),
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


@dataclass
class VictoriaPark:
    """The Victoria Park log (`victoria_park.txt`): a car's odometry (6,968 steps) and its laser's
    tree sightings (3,640 of 151 trees, x and y in the car's frame) with known association, as
    GTSAM reads it (`gtsam/slam/dataset.cpp`: a sighting's variance v is the range's, v / 10 the
    bearing's). Steps are `step` s apart (the log has no times): 0.2 s makes it 1,394 s."""

    odometry: list[tuple[int, int, np.ndarray, np.ndarray]]  # from, to, (dx, dy, dyaw), 3x3 cov
    sightings: dict[int, list[tuple[int, float, float, float]]]  # pose -> (tree, x, y, variance)
    step: float = 0.2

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

    def config(self) -> SlamConfig:
        """Odometry and a planar laser detector at base_link; no IMU, AHRS or GPS."""
        base = load_vessel("nautilus")
        off = {"enabled": False}
        frames = {"laser": FrameTransform()}
        laser = DetectorConfig(
            frame_id="laser", planar=True, classes=["tree"], movable_classes=[], max_range=100.0
        )
        return base.model_copy(
            update={
                "vessel": base.vessel.model_copy(update={"frames": frames}),
                "imu": base.imu.model_copy(update=off),
                "attitude": base.attitude.model_copy(update=off),
                "gps": base.gps.model_copy(update=off),
                "detectors": {"laser": laser},
            }
        )

    def measurements(self) -> list:
        """The odometry as an EKF's poses (its covariance summed over the steps), each sighting
        frame as a planar FeatureArray without the tree ids."""
        pose, covariance = gtsam.Pose2(), np.zeros((3, 3))
        out = [self._odometry(0, pose, covariance)]
        for k, (_, to, motion, step_covariance) in enumerate(self.odometry, start=1):
            pose = pose.compose(gtsam.Pose2(*motion))
            covariance = covariance + step_covariance
            out.append(self._odometry(k, pose, covariance))
            if to in self.sightings:
                out.append(self._frame(k, self.sightings[to]))
        return out

    def _odometry(self, k: int, pose: gtsam.Pose2, covariance: np.ndarray) -> Odometry:
        full = np.eye(6) * 1e-6  # x y z roll pitch yaw, as ROS orders a pose covariance
        full[np.ix_([0, 1, 5], [0, 1, 5])] += covariance
        half = pose.theta() / 2
        quaternion = np.array([0.0, 0.0, np.sin(half), np.cos(half)])
        position = np.array([pose.x(), pose.y(), 0.0])
        return Odometry(EPOCH + k * self.step, "odom", "base_link", position, quaternion, full)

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
            planar = jacobian @ np.diag([variance, variance / 10.0]) @ jacobian.T
            covariance = np.eye(3)
            covariance[:2, :2] = planar
            features.append(Feature("tree", np.array([x, y, 0.0]), covariance))
        return FeatureArray(EPOCH + k * self.step, "laser", "laser", tuple(features), planar=True)

    def batch_optimum(self) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        """Levenberg-Marquardt on the Pose2 graph with the known association (GTSAM's factors:
        BetweenFactorPose2, BearingRangeFactor2D). Each pose's x, y in the odometry's frame."""
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        index = {pose: k for k, pose in enumerate(self.poses())}
        graph.add(
            gtsam.PriorFactorPose2(X(0), gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 1e-3))
        )
        pose = gtsam.Pose2()
        values.insert(X(0), pose)
        for k, (_, _, motion, covariance) in enumerate(self.odometry, start=1):
            graph.add(
                gtsam.BetweenFactorPose2(
                    X(k - 1),
                    X(k),
                    gtsam.Pose2(*motion),
                    gtsam.noiseModel.Gaussian.Covariance(covariance),
                )
            )
            pose = pose.compose(gtsam.Pose2(*motion))
            values.insert(X(k), pose)
        for pose_id, sightings in self.sightings.items():
            k = index[pose_id]
            for tree, x, y, variance in sightings:
                noise = gtsam.noiseModel.Diagonal.Sigmas(np.sqrt([variance / 10.0, variance]))
                bearing = gtsam.Rot2(np.arctan2(y, x))
                graph.add(
                    gtsam.BearingRangeFactor2D(X(k), L(tree), bearing, float(np.hypot(x, y)), noise)
                )
                if not values.exists(L(tree)):
                    values.insert(L(tree), values.atPose2(X(k)).transformFrom(np.array([x, y])))
        result = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
        return np.array(
            [[result.atPose2(X(k)).x(), result.atPose2(X(k)).y()] for k in range(len(index))]
        ), {
            tree: result.atPoint2(L(tree))
            for tree in {t for s in self.sightings.values() for t, *_ in s}
        }
