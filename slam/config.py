"""Typed configuration: one pydantic model per subsystem, defaults everywhere, unknown keys refused.

Units are SI throughout; angles in config are radians unless the field name says `_deg`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class StrictModel(BaseModel):
    """Base for every config section: a misspelt key is an error, not a silent default."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)


Vector3 = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]


class SigmaBounds(StrictModel):
    """The standard deviations (square roots of a covariance's eigenvalues) a sensor can honestly
    report: below `low` it claims a precision no such sensor has, above `high` it says nothing."""

    low: float = Field(gt=0)
    high: float = Field(gt=0)

    @model_validator(mode="after")
    def _ordered(self) -> SigmaBounds:
        if self.low >= self.high:
            raise ValueError(f"low {self.low} must be below high {self.high}")
        return self


class FrameTransform(StrictModel):
    """A static transform sensor -> base_link, like a ROS static_transform_publisher.

    `translation` is the sensor origin in base_link (m); `rotation_xyzw` rotates sensor axes into
    base_link axes.
    """

    translation: Vector3 = (0.0, 0.0, 0.0)
    rotation_xyzw: Quaternion = (0.0, 0.0, 0.0, 1.0)


class ImuNoise(StrictModel):
    """Continuous-time IMU noise densities and bias random walks (defaults: Xsens MTi-630)."""

    # MTi-630 datasheet: gyro noise density 0.007 deg/s/sqrt(Hz); accel 60 ug/sqrt(Hz).
    gyro_noise_density: float = Field(1.2e-4, gt=0)  # rad/s/sqrt(Hz)
    accel_noise_density: float = Field(6.0e-4, gt=0)  # m/s^2/sqrt(Hz)
    # In-run bias instability 8 deg/h (gyro) and 10 ug (accel), modelled as random walks.
    gyro_bias_random_walk: float = Field(4.0e-6, gt=0)  # rad/s^2/sqrt(Hz)
    accel_bias_random_walk: float = Field(1.0e-4, gt=0)  # m/s^3/sqrt(Hz)
    integration_sigma: float = Field(1.0e-4, gt=0)  # m/s^2/sqrt(Hz), discretisation error
    initial_gyro_bias_sigma: float = Field(1.0e-3, gt=0)  # rad/s
    initial_accel_bias_sigma: float = Field(0.05, gt=0)  # m/s^2
    gravity: float = Field(9.81, gt=9.7, lt=9.9)  # m/s^2


class ImuConfig(StrictModel):
    enabled: bool = True
    frame_id: str = "imu_link"
    noise: ImuNoise = ImuNoise()
    # Largest gap between two samples that is still integrated; a longer one is a dropout.
    max_sample_gap: float = Field(0.1, gt=0)  # s
    # Physical bounds: a MEMS IMU's full scale (16 g, 2000 deg/s); beyond them it is a fault.
    max_specific_force: float = Field(157.0, gt=0)  # m/s^2
    max_angular_rate: float = Field(35.0, gt=0)  # rad/s


class AttitudeConfig(StrictModel):
    """AHRS orientation (roll, pitch, yaw) from the IMU's own filter."""

    enabled: bool = True
    frame_id: str = "imu_link"
    # A yaw factor per keyframe trusts the AHRS heading; near steel a magnetometer may not earn it.
    use_yaw: bool = True
    # Covariance used when a message carries none; roll/pitch 0.2 deg, yaw 1 deg (MTi-630).
    default_sigma_rad: Vector3 = (0.0035, 0.0035, 0.0175)
    # AHRS errors are correlated in time; keyframe factors are inflated by this factor.
    correlation_inflation: float = Field(3.0, ge=1.0)
    max_time_offset: float = Field(0.05, gt=0)  # s, attitude to keyframe
    sigma_bounds: SigmaBounds = SigmaBounds(low=1e-5, high=3.5)  # rad


class GpsConfig(StrictModel):
    enabled: bool = True
    frame_id: str = "gps_antenna"
    # Chi-square gate on the 3-D innovation (probability of wrongly refusing a good fix).
    gate_probability: float = Field(0.9999, gt=0.5, lt=1.0)
    robust_kernel: Literal["huber", "cauchy", "none"] = "huber"
    # On the whitened 3-D error's norm, whose mean is about 1.6 for a good fix: 1.345 (the
    # scalar Huber's) downweighted most of them (Gazebo ASV: 0.156 m against 0.134 m at 3.0).
    robust_kernel_width: float = Field(3.0, gt=0)
    # A fix whose reported sigma lies outside these bounds is refused as absurd.
    min_sigma: float = Field(0.002, gt=0)  # m
    max_sigma: float = Field(50.0, gt=0)  # m
    # Physical bounds: no fix further than this from the map datum (a harbor, a survey area),
    # none implying a speed over ground above `max_speed` since the last accepted one.
    max_datum_distance: float = Field(100e3, gt=0)  # m
    max_speed: float = Field(30.0, gt=0)  # m/s
    # Fixes of lower quality than this are refused (0 none, 1 single, 2 DGPS, 4 RTK fixed, 5 float).
    min_fix_type: int = Field(1, ge=0)
    # After this long refusing every fix the estimate, not the receiver, is the likely culprit
    # (a biased IMU after an outage, a second of bad IMU data): it is reset to the next fix
    # (gps_reset). On the KITTI IMU + GPS log (1 Hz), 10 s gave 7.8 m smoothed RMSE against the
    # fixes, 3 s 1.85 m, 1.5 s 0.70 m; a 1 s multipath burst at 10 Hz still stays refused.
    gate_reset_after: float = Field(1.5, gt=0)  # s
    # True heading (HDT/THS) as a yaw factor; the antenna baseline's yaw in base_link.
    use_heading: bool = True
    heading_offset_deg: float = Field(0.0, ge=-180, le=180)
    default_heading_sigma_deg: float = Field(0.5, gt=0)  # when the message carries none
    # Speed and course over ground (VTG/RMC) as a horizontal velocity factor. Doppler velocity
    # of a u-blox F9P is good to about 0.05 m/s; course is meaningless below min_course_speed,
    # where only "slower than the reported speed" is used.
    use_velocity: bool = True
    velocity_sigma: float = Field(0.1, gt=0)  # m/s per horizontal axis
    min_course_speed: float = Field(0.5, ge=0)  # m/s
    max_time_offset: float = Field(0.05, gt=0)  # s, heading/velocity to the keyframe


class OdometryConfig(StrictModel):
    enabled: bool = True
    frame_id: str = "odom"
    child_frame_id: str = "base_link"
    # Floor on the relative-motion covariance between two keyframes (per second of motion).
    min_translation_sigma: float = Field(0.01, gt=0)  # m/sqrt(s)
    min_rotation_sigma: float = Field(0.002, gt=0)  # rad/sqrt(s)
    max_interpolation_gap: float = Field(0.5, gt=0)  # s between two odometry twists
    max_pose_gap: float = Field(10.0, gt=0)  # s between two odometry poses (a reset beyond it)
    # Physical bounds of what odometry reports (pose: m and rad alike; twist: m/s and rad/s).
    pose_sigma_bounds: SigmaBounds = SigmaBounds(low=1e-6, high=1e5)
    twist_sigma_bounds: SigmaBounds = SigmaBounds(low=1e-6, high=1e3)
    max_speed: float = Field(30.0, gt=0)  # m/s, linear velocity magnitude
    max_angular_rate: float = Field(35.0, gt=0)  # rad/s


class AisConfig(StrictModel):
    """AIS targets (slam.sensors.ais): how far their reports are trusted, and for how long."""

    # MMSI of this vessel's own transponder: its reports are not targets even when they come
    # as another station's (VDM, e.g. echoed by a shore station).
    own_mmsi: int | None = Field(None, ge=1, le=999_999_999)
    # 1-sigma horizontal position of a report by its accuracy flag (high: "better than 10 m",
    # DGNSS-grade; low: a plain GNSS receiver), m.
    high_accuracy_sigma: float = Field(5.0, gt=0)
    low_accuracy_sigma: float = Field(15.0, gt=0)
    # How fast a target's motion may change between reports (m/s^2): the prediction's spread.
    acceleration_sigma: float = Field(0.1, gt=0)
    # A station at rest (moored, at anchor, or no speed) stays within this of its report (m):
    # it swings on its lines or chain, and reports every few seconds once under way.
    rest_sigma: float = Field(5.0, gt=0)
    # Speed and course over ground as reported: 1-sigma along (m/s) and across (deg) the course;
    # a target without them moves at up to `unknown_speed_sigma` (m/s).
    speed_sigma: float = Field(0.2, gt=0)
    course_sigma_deg: float = Field(3.0, gt=0)
    unknown_speed_sigma: float = Field(3.0, gt=0)
    # Identity: a station and a mapped vessel are one when their positions and velocities agree
    # within this chi-square gate; the pairing of the frame before is favoured by this
    # likelihood ratio, so identities do not flicker between close vessels.
    gate_probability: float = Field(0.999, gt=0.5, lt=1.0)
    identity_bonus: float = Field(10.0, ge=1.0)
    # A station this close (m) that no mapped vessel matches for this long (s) has a position
    # the sensors do not confirm: flagged `position_suspect`, never moved onto a vessel.
    verification_range: float = Field(150.0, gt=0)
    verification_time: float = Field(10.0, ge=0)
    # Aids to navigation (type 21): the mapped classes one may be, and how well its charted
    # position is known (m: a buoy swings on its chain). A matched aid's position becomes a prior
    # on its landmark, so a charted buoy corrects the map and the pose through it.
    charted_classes: list[str] = Field(default_factory=lambda: ["buoy"])
    aid_position_sigma: float = Field(3.0, gt=0)
    # A station unheard for longer drops out of the map (s). Class A at anchor reports every
    # 3 min, class B at rest every 3 min; twice that.
    target_timeout: float = Field(360.0, gt=0)


class DatumConfig(StrictModel):
    """Origin of the map frame (local ENU). Unset: the first good GPS fix."""

    latitude_deg: float | None = Field(None, ge=-90, le=90)
    longitude_deg: float | None = Field(None, ge=-180, le=180)
    altitude_m: float = 0.0

    @model_validator(mode="after")
    def _both_or_neither(self) -> DatumConfig:
        if (self.latitude_deg is None) != (self.longitude_deg is None):
            raise ValueError("datum needs both latitude_deg and longitude_deg, or neither")
        return self


class KeyframePolicy(StrictModel):
    """Thesis 3.3.1: minimum time, minimum distance, forced keyframe past a maximum distance."""

    min_interval: float = Field(0.5, gt=0)  # s since the last keyframe
    min_distance: float = Field(0.5, ge=0)  # m travelled since the last keyframe
    max_distance: float = Field(5.0, gt=0)  # m; forces a keyframe regardless of min_interval
    # A stationary vessel still needs keyframes so IMU preintegration stays short.
    max_interval: float = Field(2.0, gt=0)  # s


class RelinearizeThresholds(StrictModel):
    """How far a variable's estimate may move (per tangent component) before iSAM2 relinearizes
    the factors on it, per variable type. Why 0.01 and what loosening them costs and saves:
    docs/estimator.md, "Relinearization"."""

    rotation: float = Field(0.01, gt=0)  # rad, a keyframe's attitude
    position: float = Field(0.01, gt=0)  # m, a keyframe's position
    velocity: float = Field(0.01, gt=0)  # m/s
    landmark: float = Field(0.01, gt=0)  # m
    bias: float = Field(0.01, gt=0)  # m/s^2 and rad/s, the IMU's (and the virtual IMU's) bias


class InitializationConfig(StrictModel):
    """How the first keyframe is placed (slam/initialization.py)."""

    # Without an AHRS, heading comes from GPS course once the vessel has moved this far (its
    # sigma from the fixes' noise over the baseline); the hull's sideslip factor then refines it.
    # 2 m: the Gazebo ASV log starts at 1 s and ends 0.5 deg off (12 m: at 5 s, 3.0 deg).
    min_course_baseline: float = Field(2.0, gt=0)  # m between the two fixes
    initial_velocity_sigma: float = Field(1.0, gt=0)  # m/s
    initial_position_sigma: float = Field(0.1, gt=0)  # m, odometry-only start at the map origin
    gravity_alignment_samples: int = Field(20, ge=1)
    startup_imu_samples: int = Field(200, ge=1)  # newest samples kept while waiting to start
    # With GPS enabled, start without it once this long has passed with no fix.
    gps_wait: float = Field(10.0, gt=0)  # s since the first measurement
    # Fixes span at least this long before a start on them (course and velocity need two).
    min_fix_span: float = Field(1.0, ge=0)  # s
    # Roll and pitch at the start, from gravity or the AHRS.
    roll_pitch_sigma: float = Field(0.02, gt=0)  # rad
    # Yaw at a start without GPS: from the AHRS, or 0 (the start heading then defines the map's
    # axes, so it is held tightly).
    attitude_yaw_sigma: float = Field(0.02, gt=0)  # rad
    gauge_yaw_sigma: float = Field(0.01, gt=0)  # rad
    # A start yaw from an AHRS or a receiver heading is trusted this many times less than one
    # keyframe factor of it (the start has no other yaw to check it against).
    heading_sigma_inflation: float = Field(3.0, ge=1)
    # Yaw from the course between two fixes: sigma from their cross-track noise, bounded.
    course_yaw_sigma_min: float = Field(0.02, gt=0)  # rad
    course_yaw_sigma_max: float = Field(0.6, gt=0)  # rad
    # Without a datum or fix, a start near a configured datum may be anywhere near it.
    datum_position_sigma: float = Field(1000.0, gt=0)  # m


class EstimatorConfig(StrictModel):
    # Measurements may arrive up to this late (capture time behind the newest one seen).
    lag: float = Field(1.0, gt=0)  # s
    # Capture times further ahead of the receive time than this are refused.
    max_future: float = Field(0.5, gt=0)  # s
    # A capture time this far ahead of the newest accepted one is a clock glitch (a GPS week
    # rollover, a receiver reset) and refused, unless this many measurements in a row agree on
    # the new time base: then the clock has really changed and the estimator follows it.
    max_stamp_jump: float = Field(10.0, gt=0)  # s
    jump_confirmations: int = Field(20, ge=1)
    # The newest decisions (refusals, fixes used) and detection associations kept in memory for
    # reports and scoring; counts are kept whole. None: all (an offline replay's report).
    history_kept: int | None = Field(100_000, ge=1)
    # Seconds of keyframes the graph keeps in full; older ones are marginalized into a summary
    # (docs/estimator.md, "A bounded graph"), so update time and memory stop growing with the
    # mission. None: keep every keyframe (an offline replay's batch optimum).
    window: float | None = Field(600.0, gt=0)
    keyframes: KeyframePolicy = KeyframePolicy()
    initialization: InitializationConfig = InitializationConfig()
    relinearize_thresholds: RelinearizeThresholds = RelinearizeThresholds()
    # Relinearizing on every update costs O(graph) per keyframe; every 10th is the GTSAM default.
    relinearize_skip: int = Field(10, ge=1)
    # iSAM2's factorization. Cholesky is several times faster where landmarks tie many keyframes
    # together (a 1,000-buoy survey's update p99 at a 60 s window: 10.0 ms against 34.7 for QR,
    # benchmarks/results/marina.md); where it finds the system indeterminate (a direction held by
    # a 1e-9 sigma beside 1e3 squares past double precision) the graph refactors with QR until
    # its next restart, for good after two failures (docs/estimator.md). "qr": QR always.
    factorization: Literal["cholesky", "qr"] = "cholesky"
    # Fallback motion model between keyframes that no IMU or odometry covers: constant velocity
    # with white acceleration and rotation rate noise (a boat turns and speeds up slowly).
    fallback_velocity_sigma: float = Field(2.0, gt=0)  # m/s per sqrt(s), velocity random walk
    fallback_acceleration_sigma: float = Field(0.5, gt=0)  # m/s^2 per sqrt(Hz)
    fallback_rotation_sigma: float = Field(0.5, gt=0)  # rad/s per sqrt(Hz)


DOCK_CLASSES = ("dock_t", "dock_u", "dock_l", "dock_straight")
OBJECT_CLASSES = (*DOCK_CLASSES, "buoy", "vessel", "unknown")


class DetectorConfig(StrictModel):
    """One detector's parameters (thesis 3.3.2: each detector has its own)."""

    frame_id: str
    planar: bool = False
    # Added in quadrature to every reported covariance: detectors are optimistic.
    noise_floor_sigma: float = Field(0.05, ge=0)  # m
    min_confidence: float = Field(0.3, ge=0, le=1)
    classes: list[str] = Field(default_factory=lambda: list(OBJECT_CLASSES))
    # Classes whose objects may move; others (docks) are static whatever their estimate says.
    movable_classes: list[str] = Field(default_factory=lambda: ["vessel", "unknown"])
    # Sigma on the unseen axis of a planar sensor (effectively unconstrained).
    planar_height_sigma: float = Field(100.0, gt=0)
    # Physical bounds of a detection, in the sensor frame: range, position sigmas, size, speed.
    max_range: float = Field(500.0, gt=0)  # m
    sigma_bounds: SigmaBounds = SigmaBounds(low=1e-4, high=1e3)  # m
    max_extent: float = Field(500.0, gt=0)  # m per axis
    max_object_speed: float = Field(50.0, gt=0)  # m/s


class LandmarkConfig(StrictModel):
    """Data association, confirmation, and moving-object tracking."""

    gate_probability: float = Field(0.999, gt=0.5, lt=1.0)  # Mahalanobis gate on 3-D innovation
    # A new object enters the graph after this many consistent observations within the window;
    # a tentative unseen for a whole window expires.
    confirm_observations: int = Field(3, ge=1)
    confirm_window: float = Field(5.0, gt=0)  # s
    # Rate limit (thesis "minimum feature distance"): landmark factors only after this much travel,
    # or this much time, since the last keyframe that carried landmark factors.
    min_travel: float = Field(2.0, ge=0)  # m
    max_interval: float = Field(3.0, gt=0)  # s
    # Moving test: velocity significant at this probability, and faster than min_speed.
    moving_probability: float = Field(0.999, gt=0.5, lt=1.0)
    min_speed: float = Field(0.25, ge=0)  # m/s
    # A movable-class object (a vessel) stays tentative this long before it may be mapped as
    # static, so one that moves is caught before its factors enter the graph.
    movable_confirm_time: float = Field(2.0, ge=0)  # s
    history: int = Field(20, ge=3)  # observations kept per landmark for the motion test
    # A static landmark seen again after this long is a revisit: its NIS goes into status
    # (health.landmark_revisit_nis_per_dof), the check on the odometry's covariance.
    revisit_after: float = Field(10.0, gt=0)  # s
    # Constant-velocity tracks: white-acceleration process noise, and when unseen tracks leave.
    track_acceleration_sigma: float = Field(0.3, gt=0)  # m/s^2
    track_timeout: float = Field(10.0, gt=0)  # s
    track_id_bonus: float = Field(0.5, gt=0, le=1)  # cost factor when a detector track id agrees
    robust_kernel_width: float = Field(2.5, gt=0)  # Huber, in sigmas
    marginal_refresh: int = Field(10, ge=1)  # iSAM2 updates between landmark marginal refreshes
    # On a map of more than this many static landmarks, association may skip the joint marginal
    # of the pose and a candidate (a walk down a large map's Bayes tree, up to a second) for the
    # conservative estimate, where the pose's uncertainty at the landmark is within
    # `conservative_pose_ratio` of the detection's (docs/landmarks.md, "Marginals on a large map").
    joint_marginal_max_landmarks: int = Field(150, ge=0)
    conservative_pose_ratio: float = Field(4.0, ge=0)
    max_factors_per_keyframe: int = Field(6, ge=1)  # re-observations; new landmarks always added
    # Candidates for a detection: objects last seen this close to it (a moving object's last
    # sighting may lag; beyond this it is a new object anyway).
    association_radius: float = Field(25.0, gt=0)  # m
    # Objects not yet on the map, per m^2: a detection is a new object unless a candidate
    # explains it better (a match's likelihood density above this). Larger: a vague candidate
    # loses its detections to new objects (duplicates); smaller: it takes a neighbour's.
    # One object per 100 m square: a harbor. Victoria Park's 2,000 steps close their loops
    # from 1e-4 to 1e-3 and fail from 2e-3; at 1e-3 a dock seen through a GPS outage lands
    # 3 sigma off (tests/test_window.py).
    new_object_density: float = Field(1e-4, gt=0, lt=1)  # 1/m^2
    # Sightings near mapped objects but outside their gates are held this long and matched
    # together, with the pose's drift as their shared unknown (slam/revisits.py): a return
    # whose drift puts each old landmark just outside its gate still closes its loop once
    # `revisit_min_sightings` sightings of at least two landmarks agree. 0 s: never. A loose
    # revisit (a landmark unseen for `revisit_after`, whose offset's largest horizontal
    # variance is over `revisit_pose_ratio` times the sighting's) waits for the same agreement.
    revisit_hold: float = Field(5.0, ge=0)  # s
    revisit_min_sightings: int = Field(3, ge=2)
    revisit_pose_ratio: float = Field(4.0, ge=0)
    # Duplicates: every `merge_interval` updates, static landmarks this close whose difference
    # is known to merge_max_sigma and is zero at merge_probability are merged into one
    # (slam/merging.py); 0 m: never. Two buoys 2 m apart are 4 sigma apart at 0.5 m: never one.
    merge_radius: float = Field(3.0, ge=0)  # m
    merge_max_sigma: float = Field(0.5, gt=0)  # m, horizontal
    merge_probability: float = Field(0.95, gt=0.5, lt=1.0)
    merge_interval: int = Field(10, ge=1)  # updates


class VesselConfig(StrictModel):
    name: str = "nautilus"
    description: str = "Nautilus ASV (thesis 3.1): Ouster OS1-128, Xsens MTi-630, Holybro F9P"
    base_frame: str = "base_link"
    map_frame: str = "map"
    # A hull moves along its bow: its velocity in base_link has little sway (y) or heave (z).
    # Where no AHRS measures the yaw, a factor per keyframe (Huber, this sigma) ties yaw to the
    # course, as land vehicles' INS do with their non-holonomic constraint; a cross-current makes
    # a boat crab, hence the margin. (With an AHRS too it halves the worst error of a 60 s GPS
    # outage, at 46% more CPU: not worth it there.) None: no such factor (a thruster-driven
    # vessel that moves sideways).
    sideslip_sigma: float | None = Field(0.5, gt=0)  # m/s
    # Without an IMU or AHRS, roll, pitch and height are held level and at the waterline
    # (slam.hull): boats are planar to first order, and nothing else would measure them.
    level_sigma: float = Field(0.05, gt=0)  # rad
    height_sigma: float = Field(0.5, gt=0)  # m, about the start's height
    # Sensor frames -> base_link. base_link itself is implicit.
    frames: dict[str, FrameTransform] = Field(
        default_factory=lambda: {
            "imu_link": FrameTransform(translation=(0.0, 0.0, 0.2)),
            "gps_antenna": FrameTransform(translation=(-0.5, 0.0, 1.2)),
            "lidar": FrameTransform(translation=(0.6, 0.0, 1.0)),
            # Optical axes: x right, y down, z forward.
            "camera": FrameTransform(
                translation=(0.7, 0.0, 0.9), rotation_xyzw=(-0.5, 0.5, -0.5, 0.5)
            ),
        }
    )


class SlamConfig(StrictModel):
    """Everything one vessel's estimator needs (the service adds its own sections:
    transport.service.config.ServiceConfig)."""

    vessel: VesselConfig = VesselConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    datum: DatumConfig = DatumConfig()
    imu: ImuConfig = ImuConfig()
    attitude: AttitudeConfig = AttitudeConfig()
    gps: GpsConfig = GpsConfig()
    odometry: OdometryConfig = OdometryConfig()
    landmarks: LandmarkConfig = LandmarkConfig()
    ais: AisConfig = AisConfig()
    detectors: dict[str, DetectorConfig] = Field(
        default_factory=lambda: {
            "lidar_docks": DetectorConfig(frame_id="lidar", classes=[*DOCK_CLASSES, "unknown"]),
            "camera_objects": DetectorConfig(
                frame_id="camera", classes=["buoy", "vessel", "unknown"], noise_floor_sigma=0.2
            ),
        }
    )

    @model_validator(mode="after")
    def _sensor_frames_known(self) -> SlamConfig:
        known = set(self.vessel.frames) | {self.vessel.base_frame}
        for section in (self.imu, self.attitude, self.gps):
            if section.enabled and section.frame_id not in known:
                raise ValueError(
                    f"{type(section).__name__}.frame_id {section.frame_id!r} is not among "
                    f"vessel.frames {sorted(known)}"
                )
        for name, detector in self.detectors.items():
            if detector.frame_id not in known:
                raise ValueError(
                    f"detectors.{name}.frame_id {detector.frame_id!r} is not among "
                    f"vessel.frames {sorted(known)}"
                )
        return self
