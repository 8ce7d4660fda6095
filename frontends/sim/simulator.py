"""Deterministic harbor simulator: a vessel's true motion and the sensor data it would produce.

The vessel follows legs of constant speed and turn rate (blended smoothly between legs), rolls,
pitches and heaves in waves, and carries an IMU (white noise plus bias random walk), a GPS
antenna on a lever arm (noise, multipath runs, outages), an AHRS and optionally a Doppler log.
All randomness comes from one seeded generator, so a scenario is the same data every time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gtsam
import numpy as np
from scipy.interpolate import CubicHermiteSpline
from scipy.spatial.transform import Rotation

from frontends.sim.ais import simulate_ais
from frontends.sim.detections import DetectionTruth, DetectorSimulator
from frontends.sim.scenario import Scenario
from slam.config import SlamConfig
from slam.geodesy import Datum, LocalFrame
from slam.measurements import (
    Attitude,
    GpsFix,
    ImuSample,
    Measurement,
    Odometry,
)
from slam.sensors import kind_of

GRAVITY = np.array([0.0, 0.0, -9.81])
_GRID_STEP = 0.01  # s, for integrating heading and position


def _smoothstep(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x), 6 * x * (1 - x)


def _rotations(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    return Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll])).as_matrix()


@dataclass(frozen=True)
class TruthState:
    """True state of base_link at the times `t` (s after scenario start), vectorised."""

    t: np.ndarray
    position: np.ndarray  # (N, 3) map ENU
    velocity: np.ndarray  # (N, 3) map ENU
    acceleration: np.ndarray  # (N, 3) map ENU
    rotation: np.ndarray  # (N, 3, 3) base_link -> map
    omega_body: np.ndarray  # (N, 3) rad/s in base_link
    omega_dot_world: np.ndarray  # (N, 3) rad/s^2 in map

    def pose(self, i: int) -> gtsam.Pose3:
        return gtsam.Pose3(gtsam.Rot3(self.rotation[i]), self.position[i])


class Trajectory:
    """The vessel's true motion: smooth, continuous in acceleration, evaluable at any time."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self._starts = np.cumsum([0.0] + [leg.duration for leg in scenario.legs[:-1]])
        self._speeds = np.array([leg.speed for leg in scenario.legs])
        self._yaw_rates = np.radians([leg.yaw_rate_deg for leg in scenario.legs])
        waves = scenario.waves
        self._omega = 2 * np.pi / waves.period
        self._amplitudes = np.radians([waves.roll_amplitude_deg, waves.pitch_amplitude_deg])
        self._integrate_grid()

    def _blend(self, t: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A leg's value ramps from the previous leg's over `turn_transition` seconds."""
        tau = self.scenario.turn_transition
        value = np.full_like(t, values[0], dtype=float)
        rate = np.zeros_like(t, dtype=float)
        for start, previous, current in zip(self._starts[1:], values[:-1], values[1:], strict=True):
            s, ds = _smoothstep((t - start) / tau)
            value += (current - previous) * s
            rate += (current - previous) * ds / tau
        return value, rate

    def _integrate_grid(self) -> None:
        grid = np.arange(0.0, self.scenario.duration + 2 * _GRID_STEP, _GRID_STEP)
        speed, _ = self._blend(grid, self._speeds)
        yaw_rate, _ = self._blend(grid, self._yaw_rates)
        heading = np.radians(self.scenario.initial_heading_deg) + _cumulative(yaw_rate, grid)
        self._heading = CubicHermiteSpline(grid, heading, yaw_rate)
        vx, vy = speed * np.cos(heading), speed * np.sin(heading)
        x0, y0, _ = self.scenario.initial_position
        self._x = CubicHermiteSpline(grid, x0 + _cumulative(vx, grid), vx)
        self._y = CubicHermiteSpline(grid, y0 + _cumulative(vy, grid), vy)

    def _angles(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        w = self._omega
        roll_a, pitch_a = self._amplitudes
        roll = roll_a * np.sin(w * t)
        pitch = pitch_a * np.sin(1.31 * w * t + 0.7)
        roll_dot = roll_a * w * np.cos(w * t)
        pitch_dot = pitch_a * 1.31 * w * np.cos(1.31 * w * t + 0.7)
        return roll, pitch, self._heading(t), roll_dot, pitch_dot, self._heading(t, 1)

    def _omega_body(self, t: np.ndarray) -> np.ndarray:
        roll, pitch, _, roll_dot, pitch_dot, yaw_dot = self._angles(t)
        return np.column_stack(
            [
                roll_dot - yaw_dot * np.sin(pitch),
                pitch_dot * np.cos(roll) + yaw_dot * np.sin(roll) * np.cos(pitch),
                -pitch_dot * np.sin(roll) + yaw_dot * np.cos(roll) * np.cos(pitch),
            ]
        )

    def _omega_world(self, t: np.ndarray) -> np.ndarray:
        roll, pitch, yaw, *_ = self._angles(t)
        return np.einsum("nij,nj->ni", _rotations(roll, pitch, yaw), self._omega_body(t))

    def state(self, t: np.ndarray) -> TruthState:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        roll, pitch, yaw, *_ = self._angles(t)
        speed, speed_dot = self._blend(t, self._speeds)
        yaw_rate = self._heading(t, 1)
        heave = self.scenario.waves.heave_amplitude
        w = 0.9 * self._omega
        z0 = self.scenario.initial_position[2]
        position = np.column_stack([self._x(t), self._y(t), z0 + heave * np.sin(w * t)])
        cos, sin = np.cos(yaw), np.sin(yaw)
        velocity = np.column_stack([self._x(t, 1), self._y(t, 1), heave * w * np.cos(w * t)])
        acceleration = np.column_stack(
            [
                speed_dot * cos - speed * yaw_rate * sin,
                speed_dot * sin + speed * yaw_rate * cos,
                -heave * w * w * np.sin(w * t),
            ]
        )
        h = 1e-4
        omega_dot = (self._omega_world(t + h) - self._omega_world(t - h)) / (2 * h)
        return TruthState(
            t,
            position,
            velocity,
            acceleration,
            _rotations(roll, pitch, yaw),
            self._omega_body(t),
            omega_dot,
        )


def _cumulative(rate: np.ndarray, grid: np.ndarray) -> np.ndarray:
    steps = 0.5 * (rate[1:] + rate[:-1]) * np.diff(grid)
    return np.concatenate([[0.0], np.cumsum(steps)])


@dataclass
class SimulatedRun:
    scenario: Scenario
    measurements: list[Measurement]
    truth_times: np.ndarray  # s since epoch
    truth_poses: list[gtsam.Pose3]
    trajectory: Trajectory
    detection_truth: list[DetectionTruth] = field(default_factory=list)
    arrivals: list[float] = field(default_factory=list)  # s since epoch, parallel to measurements

    def truth_at(self, stamps: np.ndarray) -> TruthState:
        """True state at capture times (s since epoch)."""
        return self.trajectory.state(np.asarray(stamps) - self.scenario.start_time)

    def ground_truth_map(self) -> list[dict]:
        return [
            {
                "id": obj.id,
                "class": obj.object_class,
                "position": list(obj.position),
                "yaw_deg": obj.yaw_deg,
                "extent": [obj.length, obj.width, obj.height],
                "velocity": list(obj.velocity),
                "moving": any(v != 0 for v in obj.velocity),
                "moving_from": self.scenario.start_time + obj.moving_from,
            }
            for obj in self.scenario.objects
        ]


class Simulator:
    """Turns a scenario and a vessel config into time-ordered measurements and ground truth."""

    def __init__(self, scenario: Scenario, vessel: SlamConfig) -> None:
        self.scenario = scenario
        self.vessel = vessel
        self.rng = np.random.default_rng(scenario.seed)
        self.trajectory = Trajectory(scenario)
        lat, lon, h = scenario.datum
        self.local_frame = LocalFrame(Datum(lat, lon, h))

    def _frame(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        transform = self.vessel.vessel.frames[name]
        return np.array(transform.translation), Rotation.from_quat(
            transform.rotation_xyzw
        ).as_matrix()

    def run(self) -> SimulatedRun:
        measurements: list[Measurement] = []
        measurements += self._imu()
        if self.scenario.attitude.enabled:
            measurements += self._attitude()
        if self.scenario.gps.enabled:
            measurements += self._gps()
        if self.scenario.odometry.enabled:
            measurements += self._odometry()
        arrivals = [(m.stamp, kind_of(m).rank, m) for m in measurements]
        detections, detection_truth = DetectorSimulator(
            self.scenario, self.vessel, self.trajectory, self.rng
        ).run()
        arrivals += [(arrival, kind_of(array).rank, array) for arrival, array in detections]
        heard = simulate_ais(self.scenario, self.local_frame, self.rng)
        arrivals += [(arrival, kind_of(report).rank, report) for arrival, report in heard]
        # The list is in arrival order: detections come after their capture by their latency.
        arrivals.sort(key=lambda entry: (entry[0], entry[1]))
        measurements = [entry[2] for entry in arrivals]
        arrival_times = [float(entry[0]) for entry in arrivals]
        truth_t = np.arange(0.0, self.scenario.duration, 1.0 / self.scenario.ground_truth_rate)
        truth = self.trajectory.state(truth_t)
        poses = [truth.pose(i) for i in range(len(truth_t))]
        return SimulatedRun(
            self.scenario,
            measurements,
            truth_t + self.scenario.start_time,
            poses,
            self.trajectory,
            detection_truth,
            arrival_times,
        )

    def _times(self, rate: float, offset: float = 0.0) -> np.ndarray:
        return np.arange(offset, self.scenario.duration, 1.0 / rate)

    def _imu(self) -> list[ImuSample]:
        sim, noise = self.scenario.imu, self.vessel.imu.noise
        dt = 1.0 / sim.rate
        t = self._times(sim.rate)
        # Each sample stands for the interval after it (zero-order hold): its value at the midpoint.
        truth = self.trajectory.state(t + 0.5 * dt)
        lever, mount = self._frame(self.vessel.imu.frame_id)
        lever_world = np.einsum("nij,j->ni", truth.rotation, lever)
        omega_world = np.einsum("nij,nj->ni", truth.rotation, truth.omega_body)
        accel_world = (
            truth.acceleration
            + np.cross(truth.omega_dot_world, lever_world)
            + np.cross(omega_world, np.cross(omega_world, lever_world))
        )
        force_body = np.einsum("nji,nj->ni", truth.rotation, accel_world - GRAVITY)
        force = force_body @ mount  # mount.T @ f for each row
        gyro = truth.omega_body @ mount
        n = len(t)
        accel_bias = np.array(sim.initial_accel_bias) + np.cumsum(
            self.rng.normal(0, noise.accel_bias_random_walk * np.sqrt(dt), (n, 3)), axis=0
        )
        gyro_bias = np.array(sim.initial_gyro_bias) + np.cumsum(
            self.rng.normal(0, noise.gyro_bias_random_walk * np.sqrt(dt), (n, 3)), axis=0
        )
        force = (
            force + accel_bias + self.rng.normal(0, noise.accel_noise_density / np.sqrt(dt), (n, 3))
        )
        gyro = gyro + gyro_bias + self.rng.normal(0, noise.gyro_noise_density / np.sqrt(dt), (n, 3))
        start, frame = self.scenario.start_time, self.vessel.imu.frame_id
        return [ImuSample(float(start + t[i]), frame, force[i], gyro[i]) for i in range(n)]

    def _attitude(self) -> list[Attitude]:
        sim = self.scenario.attitude
        t = self._times(sim.rate, offset=0.5 / sim.rate)
        truth = self.trajectory.state(t)
        _, mount = self._frame(self.vessel.attitude.frame_id)
        noise = Rotation.from_rotvec(self.rng.normal(0, 1, (len(t), 3)) * np.array(sim.sigma_rad))
        measured = Rotation.from_matrix(truth.rotation @ mount) * noise
        covariance = np.diag(np.square(sim.sigma_rad))
        start, frame = self.scenario.start_time, self.vessel.attitude.frame_id
        quats = measured.as_quat()
        return [Attitude(float(start + t[i]), frame, quats[i], covariance) for i in range(len(t))]

    def _gps(self) -> list[GpsFix]:
        sim = self.scenario.gps
        t = self._times(sim.rate, offset=0.25 / sim.rate)
        truth = self.trajectory.state(t)
        lever, _ = self._frame(self.vessel.gps.frame_id)
        antenna = truth.position + np.einsum("nij,j->ni", truth.rotation, lever)
        sigma_h, sigma_v = sim.sigmas()
        sigmas = np.array([sigma_h, sigma_h, sigma_v])
        measured = antenna + self.rng.normal(0, 1, antenna.shape) * sigmas
        for run in sim.multipath:
            first = int(np.searchsorted(t, run.start))
            measured[first : first + run.count] += np.array(run.offset)
        keep = np.ones(len(t), dtype=bool)
        for outage in sim.outages:
            keep &= ~((t >= outage.start) & (t < outage.start + outage.duration))
        covariance = np.diag(sigmas**2)
        fix_type = 4 if sim.grade == "rtk" else 1
        heading, speed, course = self._gnss_motion(truth, lever, len(t))
        fixes = []
        for i in np.flatnonzero(keep):
            lat, lon, h = self.local_frame.to_wgs84(measured[i])
            fixes.append(
                GpsFix(
                    float(self.scenario.start_time + t[i]),
                    self.vessel.gps.frame_id,
                    lat,
                    lon,
                    h,
                    covariance,
                    fix_type,
                    14,
                    None if heading is None else float(heading[i]),
                    sim.heading_sigma_deg,
                    None if speed is None else float(speed[i]),
                    None if course is None else float(course[i]),
                )
            )
        return fixes

    def _gnss_motion(self, truth, lever: np.ndarray, n: int):
        """True heading of a baseline along base_link x, and the antenna's speed and course over
        ground, each with the scenario's noise (None when the receiver does not send it). The
        noise is drawn only when enabled, so other scenarios keep their random sequence."""
        sim = self.scenario.gps
        heading = speed = course = None
        if sim.heading_sigma_deg is not None:
            forward = truth.rotation[:, :, 0]
            true_heading = np.degrees(np.arctan2(forward[:, 0], forward[:, 1]))
            heading = (true_heading + self.rng.normal(0, sim.heading_sigma_deg, n)) % 360.0
        if sim.velocity_sigma is not None:
            lever_velocity = np.einsum(
                "nij,nj->ni", truth.rotation, np.cross(truth.omega_body, lever)
            )
            ground = (truth.velocity + lever_velocity)[:, :2]
            ground = ground + self.rng.normal(0, sim.velocity_sigma, (n, 2))
            speed = np.linalg.norm(ground, axis=1)
            course = np.degrees(np.arctan2(ground[:, 0], ground[:, 1])) % 360.0
        return heading, speed, course

    def _odometry(self) -> list[Odometry]:
        sim = self.scenario.odometry
        t = self._times(sim.rate, offset=0.1 / sim.rate)
        truth = self.trajectory.state(t)
        n = len(t)
        linear = np.einsum("nji,nj->ni", truth.rotation, truth.velocity)
        linear = linear + self.rng.normal(0, sim.linear_sigma, (n, 3))
        angular = truth.omega_body + self.rng.normal(0, sim.angular_sigma, (n, 3))
        covariance = np.diag([sim.linear_sigma**2] * 3 + [sim.angular_sigma**2] * 3)
        config = self.vessel.odometry
        return [
            Odometry(
                float(self.scenario.start_time + t[i]),
                config.frame_id,
                config.child_frame_id,
                linear_velocity=linear[i],
                angular_velocity=angular[i],
                twist_covariance=covariance,
            )
            for i in range(n)
        ]
