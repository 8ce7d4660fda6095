"""The service's configuration: the vessel's estimator config plus the daemon's own sections
(Zenoh session, queues, rates, data directory). One vessel file holds both."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, model_validator

from slam.config import SlamConfig, StrictModel


class ZenohConfig(StrictModel):
    """The daemon's Zenoh session. Embedded default: a peer on loopback, no router, no scouting.

    `settings` passes any Zenoh config key through (JSON5 paths such as "transport/link/tls" or
    "access_control" mapped to their values), for router endpoints, TLS, user/password and ACLs.
    """

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = Field(default_factory=list)
    multicast_scouting: bool = False
    settings: dict[str, Any] = Field(default_factory=dict)


class QueueConfig(StrictModel):
    """Bounded queues between Zenoh callbacks and the estimator worker.

    Policy: a full input queue refuses the newest message (counted per key and reported on the
    diagnostics channel); nothing is dropped silently and nothing already queued is lost.
    """

    inputs: int = Field(20000, ge=10)
    input_bytes: int = Field(64 * 2**20, ge=2**20)  # payload bytes the input queue may hold
    queries: int = Field(256, ge=1)


class DaemonConfig(StrictModel):
    # Key prefix: inputs under <prefix>/sensors/**, outputs under <prefix>/slam/**.
    prefix: str = "asv/nautilus"
    pose_rate: float = Field(10.0, gt=0, le=200)  # Hz on <prefix>/slam/pose
    status_rate: float = Field(1.0, gt=0)  # Hz on <prefix>/slam/status
    # Most landmark change messages a second on <prefix>/slam/map/changes (live detections are
    # pushed as they arrive).
    map_changes_rate: float = Field(5.0, gt=0)
    # Most results a second the estimator process sends the Zenoh-facing one (after its iSAM2
    # updates): the map and pose queries answer from the latest.
    snapshot_rate: float = Field(25.0, gt=0)
    # Niceness the estimator process adds to its own: on a shared core the Zenoh-facing process
    # (light, and what the autopilot waits on) preempts an iSAM2 update instead of queueing
    # behind it.
    estimator_nice: int = Field(5, ge=0, le=19)
    queues: QueueConfig = QueueConfig()
    data_dir: str = "runs/daemon"  # recording segments and recovery
    fsync: bool = False  # fsync each line; flush alone already survives a process kill
    rotate_bytes: int = Field(256 * 1024 * 1024, ge=1024)  # start a new segment past this size
    max_payload_bytes: int = Field(262144, ge=1024)
    # The estimator process is restarted from the recording when it has made no progress this
    # long with inputs waiting (hung, or its results no longer reach the daemon).
    watchdog_timeout: float = Field(30.0, gt=0)  # s
    # The estimator process checkpoints itself this often (s), so that a restart replays only
    # what was recorded after the newest checkpoint (transport.service.checkpoint); None: never,
    # a restart replays the whole recording.
    checkpoint_interval: float | None = Field(30.0, gt=0)
    checkpoints_kept: int = Field(2, ge=1)
    # The live view (transport.view): a Foxglove WebSocket on this port (0: a free one, logged);
    # None: off. `slam run --foxglove [PORT]` sets it. Loopback unless the host says otherwise.
    foxglove_port: int | None = Field(None, ge=0, le=65535)
    foxglove_host: str = "127.0.0.1"
    # The live view's channels also recorded as MCAP in the data folder as the daemon runs
    # (`view-<start time>-<pid>.mcap`; `slam run --view-mcap`), served or not.
    view_mcap: bool = False


class Ros2Config(StrictModel):
    """ROS 2 topics the daemon takes as inputs, as CDR (docs/ros2.md), on the keys of one of two
    conventions: zenoh-bridge-ros2dds (`bridge`: the topic's name without the leading slash,
    under the bridge's `namespace` if it has one) or rmw_zenoh (`<domain_id>/<topic>/<DDS
    type>/<type hash>`). Example: `topics = {"/fix" = "gps", "/imu/data" = "imu"}`."""

    keys: Literal["bridge", "rmw_zenoh"] = "bridge"
    namespace: str = ""  # the bridge's --namespace
    domain_id: int = Field(0, ge=0, le=232)  # ROS_DOMAIN_ID, for rmw_zenoh
    topics: dict[str, Literal["gps", "imu", "odometry", "twist"]] = Field(default_factory=dict)
    # Target lists (vision_msgs/Detection3DArray): topic -> the detector (of [detectors]) they are
    detections: dict[str, str] = Field(default_factory=dict)
    # Topics the daemon publishes on (transport.ros2.outputs): at `pose_rate` the fused pose as
    # nav_msgs/Odometry, geometry_msgs/PoseWithCovarianceStamped, sensor_msgs/NavSatFix and
    # tf2_msgs/TFMessage (map -> odom -> base_link, conventionally on /tf); at `map_changes_rate`
    # the topological map as visualization_msgs/MarkerArray ("markers")
    outputs: dict[str, Literal["odometry", "pose", "fix", "tf", "markers"]] = Field(
        default_factory=dict
    )
    # ROS frame_id -> the vessel's frame (a frame_id not listed is taken as the vessel's own)
    frames: dict[str, str] = Field(default_factory=dict)


MavlinkInputMessage = Literal[
    "HIGHRES_IMU",
    "SCALED_IMU",
    "ATTITUDE",
    "ATTITUDE_QUATERNION",
    "GPS_RAW_INT",
    "GPS_INPUT",
    "SYSTEM_TIME",
]


class MavlinkConfig(StrictModel):
    """`slam bridge mavlink` (transport.mavlink, docs/mavlink.md): who the bridge is on the
    autopilot's link and what it sends back."""

    # The companion's ids: the autopilot's system, MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY.
    system_id: int = Field(1, ge=1, le=255)
    component_id: int = Field(197, ge=1, le=255)
    odometry_rate: float = Field(10.0, gt=0, le=200)  # Hz of ODOMETRY (at most the pose rate)
    obstacle_rate: float = Field(2.0, gt=0, le=50)  # Hz of the OBSTACLE_DISTANCE_3D sweep
    obstacles: int = Field(20, ge=1, le=200)  # nearest mapped and live obstacles per sweep
    # OBSTACLE_DISTANCE_3D per obstacle (ArduPilot), OBSTACLE_DISTANCE sectors (PX4), or both.
    obstacle_messages: Literal["3d", "sectors", "both"] = "3d"
    min_distance: float = Field(0.5, ge=0)  # m, the range the autopilot is told to trust
    max_distance: float = Field(200.0, gt=0)  # m
    uere: float = Field(3.0, gt=0)  # m, for a GPS message with HDOP but no accuracy
    # Asked of the autopilot (MAV_CMD_SET_MESSAGE_INTERVAL) once it is heard, Hz by message:
    # what the estimator needs; ArduPilot's own stream defaults are a few Hz at most.
    message_rates: dict[MavlinkInputMessage, float] = Field(
        default_factory=lambda: {
            "HIGHRES_IMU": 50.0,
            "ATTITUDE_QUATERNION": 10.0,
            "GPS_RAW_INT": 5.0,
            "SYSTEM_TIME": 1.0,
        }
    )


class ServiceConfig(SlamConfig):
    """Everything one vessel's daemon or replay needs: the estimator's sections and the
    service's."""

    zenoh: ZenohConfig = ZenohConfig()
    daemon: DaemonConfig = DaemonConfig()
    ros2: Ros2Config = Ros2Config()
    mavlink: MavlinkConfig = MavlinkConfig()

    @model_validator(mode="after")
    def _target_lists_have_detectors(self) -> ServiceConfig:
        for topic, detector in self.ros2.detections.items():
            if detector not in self.detectors:
                raise ValueError(
                    f"ros2.detections[{topic!r}]: detector {detector!r} is not among "
                    f"detectors {sorted(self.detectors)}"
                )
        return self
