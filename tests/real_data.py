"""Real logs shipped inside the gtsam wheel (read at run time with `gtsam.findExampleDataFile`,
never copied here), as asv-slam measurements.

KITTI (`KittiEquivBiasedImu.txt`, `KittiGps_converted.txt`, with its metadata): a car's IMU at
100 Hz and GPS at 1 Hz (local metres, placed here at an arbitrary WGS84 datum), the IMU noise from
the log's own metadata; GPS sigma 0.26 m (variance 0.07), as GTSAM's IMUKittiExampleGPS uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from slam.config import FrameTransform, SlamConfig
from slam.geodesy import Datum, LocalFrame
from slam.measurements import GpsFix, ImuSample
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

    def fixes_in(self, frame: LocalFrame) -> tuple[np.ndarray, np.ndarray]:
        """The fixes' stamps and positions in another map frame (the estimator's)."""
        source = LocalFrame(DATUM)
        positions = np.array([frame.to_map(*source.to_wgs84(row[1:4])) for row in self.gps])
        return EPOCH + self.gps[:, 0], positions
