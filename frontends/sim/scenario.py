"""Scenario definitions for the harbor simulator (loaded from configs/scenarios/*.toml)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from slam.config import StrictModel, Vector3


class Leg(StrictModel):
    """A stretch of the vessel's path: hold `speed` (m/s) and turn at `yaw_rate_deg` (deg/s)."""

    duration: float = Field(gt=0)  # s
    speed: float = Field(ge=0, le=15)  # m/s
    yaw_rate_deg: float = 0.0  # deg/s, positive turns left (counter-clockwise seen from above)


class Waves(StrictModel):
    roll_amplitude_deg: float = Field(3.0, ge=0)
    pitch_amplitude_deg: float = Field(1.5, ge=0)
    heave_amplitude: float = Field(0.15, ge=0)  # m
    period: float = Field(5.0, gt=0)  # s


class ImuSim(StrictModel):
    rate: float = Field(200.0, ge=50, le=1000)  # Hz
    # True constant-plus-random-walk biases start here (sensor frame).
    initial_accel_bias: Vector3 = (0.02, -0.015, 0.03)  # m/s^2
    initial_gyro_bias: Vector3 = (2e-4, -1.5e-4, 3e-4)  # rad/s


class Outage(StrictModel):
    start: float = Field(ge=0)  # s after scenario start
    duration: float = Field(gt=0)  # s


class Multipath(StrictModel):
    """A run of `count` consecutive fixes displaced by `offset` (ENU, m), reported as healthy."""

    start: float = Field(ge=0)
    count: int = Field(1, ge=1)
    offset: Vector3 = (20.0, 0.0, 0.0)


class GpsSim(StrictModel):
    enabled: bool = True
    rate: float = Field(10.0, ge=1, le=20)  # Hz
    grade: Literal["standard", "rtk"] = "standard"
    sigma_horizontal: float | None = Field(None, gt=0)  # m; default from the grade
    sigma_vertical: float | None = Field(None, gt=0)
    outages: list[Outage] = Field(default_factory=list)
    multipath: list[Multipath] = Field(default_factory=list)
    # A dual-antenna receiver's true heading (HDT/THS) with this 1-sigma; None: no heading.
    heading_sigma_deg: float | None = Field(None, gt=0)
    # Doppler speed and course over ground (VTG) with this 1-sigma per axis; None: not sent.
    velocity_sigma: float | None = Field(None, gt=0)  # m/s

    def sigmas(self) -> tuple[float, float]:
        default_h, default_v = (1.0, 1.5) if self.grade == "standard" else (0.02, 0.03)
        return self.sigma_horizontal or default_h, self.sigma_vertical or default_v


class AttitudeSim(StrictModel):
    enabled: bool = True
    rate: float = Field(50.0, gt=0)
    sigma_rad: Vector3 = (0.0035, 0.0035, 0.0175)


class OdometrySim(StrictModel):
    """Doppler-log style body velocity (twist odometry)."""

    enabled: bool = False
    rate: float = Field(10.0, gt=0)
    linear_sigma: float = Field(0.03, gt=0)  # m/s
    angular_sigma: float = Field(0.005, gt=0)  # rad/s


class WorldObject(StrictModel):
    """A landmark in the harbor: docks never move, buoys are moored, vessels may move."""

    id: str
    object_class: Literal["dock_t", "dock_u", "dock_l", "dock_straight", "buoy", "vessel"]
    position: Vector3  # map ENU at scenario start, m
    yaw_deg: float = 0.0
    length: float = Field(10.0, gt=0)  # m, along the object's x axis
    width: float = Field(2.0, gt=0)  # m
    height: float = Field(1.0, gt=0)  # m above water
    velocity: Vector3 = (0.0, 0.0, 0.0)  # m/s in map ENU; non-zero for a moving vessel
    moving_from: float = 0.0  # s after scenario start

    def position_at(self, t: float):
        """Map position at `t` s after scenario start."""
        moved = max(0.0, t - self.moving_from)
        return tuple(p + v * moved for p, v in zip(self.position, self.velocity, strict=True))

    @property
    def radius(self) -> float:
        return 0.5 * max(self.length, self.width)


class DetectorSim(StrictModel):
    """A simulated detector: which objects it sees, how far, how well, how late."""

    enabled: bool = True
    rate: float = Field(10.0, gt=0)  # Hz
    range: float = Field(80.0, gt=0)  # m
    fov_deg: float = Field(360.0, gt=0, le=360)  # horizontal, centred on the sensor's forward
    classes: list[str] = Field(default_factory=lambda: ["dock_t", "dock_u", "dock_straight"])
    sigma_along: float = Field(0.10, gt=0)  # m at zero range, along the line of sight
    sigma_across: float = Field(0.10, gt=0)  # m at zero range, across it
    sigma_per_meter: float = Field(0.004, ge=0)  # growth of both with range
    miss_probability: float = Field(0.05, ge=0, le=1)
    latency: float = Field(0.05, ge=0)  # s from capture to delivery
    dropouts: list[Outage] = Field(default_factory=list)  # detector silent
    track_ids: bool = False  # whether the detector reports its own track ids


class FalseDetection(StrictModel):
    """A misdetection: at `start` (for `count` frames) `object_id` is also reported as
    `as_class`, displaced by `offset` (map frame) - the thesis's ship stern seen as a U dock."""

    detector: str
    start: float
    count: int = Field(1, ge=1)
    object_id: str
    as_class: str
    offset: Vector3 = (0.0, 0.0, 0.0)


class LateDetection(StrictModel):
    """The frame of `detector` captured at `start` arrives `delay` seconds late (thesis 4.2.4)."""

    detector: str
    start: float
    delay: float = Field(0.2, gt=0)


class AisTransponder(StrictModel):
    """An object that transmits AIS, as this vessel's receiver would decode it: position
    reports every `interval` s under way (ITU-R M.1371 class A: 2-10 s by speed and turn;
    class B: 30 s), every `anchored_interval` s at rest, static data every `static_interval` s;
    positions from the station's own GNSS (`position_sigma` per axis), plus `position_offset`
    for a transmitter that reports a wrong position."""

    object_id: str
    mmsi: int = Field(ge=1, le=999_999_999)
    name: str = ""
    ais_class: Literal["A", "B"] = "A"
    ship_type: int = Field(70, ge=0, le=99)  # 70: cargo, 60: passenger, 37: pleasure craft
    antenna: tuple[float, float] = (0.0, 0.0)  # m forward and left of the hull's centre
    interval: float = Field(10.0, gt=0)  # s under way
    anchored_interval: float = Field(180.0, gt=0)  # s at rest
    static_interval: float = Field(360.0, gt=0)  # s
    position_sigma: float = Field(2.0, ge=0)  # m per horizontal axis
    position_offset: Vector3 = (0.0, 0.0, 0.0)  # m in map ENU, added to every report
    delay: float = Field(0.5, ge=0)  # s from the fix to its reception
    # An aid to navigation (type 21, a charted buoy or beacon): its charted position every
    # `anchored_interval` s (3 min, as AtoN stations report), no motion, no static data.
    aid_type: int | None = Field(None, ge=1, le=31)  # e.g. 22: cardinal mark N ... 30: special


class LateReport(StrictModel):
    """The report of `mmsi` fixed nearest `start` s is heard `delay` s late (a repeater)."""

    mmsi: int
    start: float
    delay: float = Field(5.0, gt=0)


class AisSim(StrictModel):
    transponders: list[AisTransponder] = Field(default_factory=list)
    late_reports: list[LateReport] = Field(default_factory=list)


def _default_detectors() -> dict[str, DetectorSim]:
    return {
        "lidar_docks": DetectorSim(),
        "camera_objects": DetectorSim(
            rate=15.0,
            fov_deg=80.0,
            classes=["buoy", "vessel"],
            sigma_along=0.15,
            sigma_across=0.05,
            sigma_per_meter=0.005,
            latency=0.08,
            track_ids=True,
        ),
    }


class Scenario(StrictModel):
    name: str
    description: str = ""
    vessel: str = "nautilus"
    seed: int = 1
    start_time: float = 1_760_000_000.0  # s since epoch of the first sample
    datum: Vector3 = (41.1850, -8.7060, 0.0)  # lat deg, lon deg, h m (Leixoes harbour, Porto)
    initial_position: Vector3 = (0.0, 0.0, 0.0)  # map ENU, m
    initial_heading_deg: float = 0.0  # ENU yaw: 0 east, 90 north
    turn_transition: float = Field(2.0, gt=0)  # s to ramp speed and yaw rate between legs
    legs: list[Leg]
    waves: Waves = Waves()
    imu: ImuSim = ImuSim()
    gps: GpsSim = GpsSim()
    attitude: AttitudeSim = AttitudeSim()
    odometry: OdometrySim = OdometrySim()
    objects: list[WorldObject] = Field(default_factory=list)
    detectors: dict[str, DetectorSim] = Field(default_factory=_default_detectors)
    false_detections: list[FalseDetection] = Field(default_factory=list)
    late_detections: list[LateDetection] = Field(default_factory=list)
    ais: AisSim = AisSim()
    ground_truth_rate: float = Field(20.0, gt=0)  # Hz in ground_truth.tum

    @property
    def duration(self) -> float:
        return sum(leg.duration for leg in self.legs)
