"""`slam export`: a recording and its estimate as one MCAP file that Foxglove (or any MCAP
reader) opens, written with foxglove-sdk's MCAP writer: ROS 2 channels with their message
definitions (ros2msg schemas as rosbag2 writes them, CDR messages), and the map as Foxglove's
own SceneUpdate (protobuf).

- /gps/fix (sensor_msgs/NavSatFix), /imu/data (sensor_msgs/Imu), /odom/twist
  (geometry_msgs/TwistWithCovarianceStamped): the recording's inputs;
- /slam/pose (geometry_msgs/PoseStamped): each keyframe's smoothed pose in `map`;
- /slam/path (nav_msgs/Path): the whole smoothed trajectory, at the end;
- /slam/map (visualization_msgs/MarkerArray): the topological map in the thesis's scheme, as
  the daemon's markers output draws it (transport.ros2.markers);
- /slam/diagnostics (diagnostic_msgs/DiagnosticArray): each refusal, at its capture time;
- /slam/scene (foxglove.SceneUpdate): the final map as the live view draws it.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import foxglove

from slam.config import SlamConfig
from transport.ros2.markers import graph_markers
from transport.ros2.messages import ros_header, to_ros, typestore
from transport.service.views import graph, landmark_entries
from transport.tools.replay import run_recording
from transport.view.live_view import scene_update
from transport.wire.recording import read_messages
from transport.wire.schema import to_measurements

TOPICS = {
    "/gps/fix": "sensor_msgs/msg/NavSatFix",
    "/imu/data": "sensor_msgs/msg/Imu",
    "/odom/twist": "geometry_msgs/msg/TwistWithCovarianceStamped",
    "/slam/pose": "geometry_msgs/msg/PoseStamped",
    "/slam/path": "nav_msgs/msg/Path",
    "/slam/map": "visualization_msgs/msg/MarkerArray",
    "/slam/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
SCENE_TOPIC = "/slam/scene"  # foxglove.SceneUpdate (protobuf), as the live view draws it
_INPUT_TOPICS = {
    "sensor_msgs/msg/NavSatFix": "/gps/fix",
    "sensor_msgs/msg/Imu": "/imu/data",
    "geometry_msgs/msg/TwistWithCovarianceStamped": "/odom/twist",
}


def export_mcap(recording: Path, out: Path, config: SlamConfig) -> dict:
    """Replay `recording` and write it with its estimate to `out` (.mcap, replaced if it
    exists); returns the messages written per topic."""
    from foxglove import channels as foxglove_channels  # the SDK: only for the export

    estimator = run_recording(recording, config).estimator
    counts: Counter = Counter()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    context = foxglove.Context()
    writer = foxglove.open_mcap(out, allow_overwrite=True, context=context)
    try:
        ros_channels = {
            topic: foxglove.Channel(
                topic, schema=_ros2msg(type_name), message_encoding="cdr", context=context
            )
            for topic, type_name in TOPICS.items()
        }

        def write(topic: str, stamp: float, message) -> None:
            data = bytes(typestore().serialize_cdr(message, TOPICS[topic]))
            ros_channels[topic].log(data, log_time=round(stamp * 1e9))
            counts[topic] += 1

        _write_inputs(recording, write)
        end = _write_estimate(estimator, write)
        if end is not None:
            scene = foxglove_channels.SceneUpdateChannel(SCENE_TOPIC, context=context)
            update = scene_update(end, graph(estimator), landmark_entries(estimator), [])
            scene.log(update, log_time=round(end * 1e9))
            counts[SCENE_TOPIC] += 1
    finally:
        writer.close()
    return dict(counts)


def _ros2msg(type_name: str) -> foxglove.Schema:
    """A ROS 2 type's schema as rosbag2 writes it in MCAP: its .msg text with its dependencies."""
    text, _ = typestore().generate_msgdef(type_name, ros_version=2)
    return foxglove.Schema(name=type_name, encoding="ros2msg", data=text.encode())


def _write_inputs(recording: Path, write) -> None:
    for _, message in read_messages(recording):
        for measurement in to_measurements(message):
            ros = to_ros(measurement)
            if ros is not None:
                write(_INPUT_TOPICS[ros[0]], measurement.stamp, ros[1])


def _write_estimate(estimator, write) -> float | None:
    """The estimate's channels; returns the newest keyframe's stamp (None without one)."""
    types = typestore().types
    trajectory = estimator.trajectory()
    if not trajectory:
        return None
    poses = []
    for stamp, pose in trajectory:
        stamped = types["geometry_msgs/msg/PoseStamped"](
            header=ros_header(stamp, "map"), pose=_pose(pose)
        )
        poses.append(stamped)
        write("/slam/pose", stamp, stamped)
    end = trajectory[-1][0]
    write("/slam/path", end, types["nav_msgs/msg/Path"](header=ros_header(end, "map"), poses=poses))
    write("/slam/map", end, graph_markers(graph(estimator)))
    for decision in estimator.ledger.since(0):
        if not decision.accepted:
            write("/slam/diagnostics", decision.stamp, _diagnostic(decision))
    return end


def _pose(pose):
    types = typestore().types
    q = pose.rotation().toQuaternion()
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](*pose.translation()),
        orientation=types["geometry_msgs/msg/Quaternion"](x=q.x(), y=q.y(), z=q.z(), w=q.w()),
    )


def _diagnostic(decision):
    types = typestore().types
    status = types["diagnostic_msgs/msg/DiagnosticStatus"](
        level=types["diagnostic_msgs/msg/DiagnosticStatus"].WARN,
        name=decision.key or "slam/estimator",
        message=decision.reason,
        hardware_id="",
        values=[types["diagnostic_msgs/msg/KeyValue"](key="detail", value=decision.detail[:500])],
    )
    return types["diagnostic_msgs/msg/DiagnosticArray"](
        header=ros_header(decision.stamp, "map"), status=[status]
    )
