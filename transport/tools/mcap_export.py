"""`slam export`: a recording and its estimate as one MCAP file that Foxglove (or any MCAP
reader) opens: ROS 2 channels with their message definitions (ros2msg schemas, CDR messages),
written with rosbags' rosbag2 writer in its MCAP storage.

- /gps/fix (sensor_msgs/NavSatFix), /imu/data (sensor_msgs/Imu): the recording's inputs;
- /slam/pose (geometry_msgs/PoseStamped): each keyframe's smoothed pose in `map`;
- /slam/path (nav_msgs/Path): the whole smoothed trajectory, at the end;
- /slam/map (visualization_msgs/MarkerArray): the topological map in the thesis's scheme, as
  the daemon's markers output draws it (transport.ros2.markers);
- /slam/diagnostics (diagnostic_msgs/DiagnosticArray): each refusal, at its capture time.
"""

from __future__ import annotations

import shutil
import tempfile
from collections import Counter
from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer

from slam.config import SlamConfig
from transport.ros2.markers import graph_markers
from transport.ros2.messages import ros_header, to_ros, typestore
from transport.service.views import graph
from transport.tools.replay import run_recording
from transport.wire.recording import read_messages
from transport.wire.schema import to_measurements

TOPICS = {
    "/gps/fix": "sensor_msgs/msg/NavSatFix",
    "/imu/data": "sensor_msgs/msg/Imu",
    "/slam/pose": "geometry_msgs/msg/PoseStamped",
    "/slam/path": "nav_msgs/msg/Path",
    "/slam/map": "visualization_msgs/msg/MarkerArray",
    "/slam/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
_INPUT_TOPICS = {"sensor_msgs/msg/NavSatFix": "/gps/fix", "sensor_msgs/msg/Imu": "/imu/data"}


def export_mcap(recording: Path, out: Path, config: SlamConfig) -> dict:
    """Replay `recording` and write it with its estimate to `out` (.mcap); returns the
    messages written per topic."""
    estimator = run_recording(recording, config).estimator
    counts: Counter = Counter()
    with tempfile.TemporaryDirectory() as folder:
        bag = Path(folder) / "bag"
        with Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP) as writer:
            channels = {
                topic: writer.add_connection(topic, type_name, typestore=typestore())
                for topic, type_name in TOPICS.items()
            }

            def write(topic: str, stamp: float, message) -> None:
                data = typestore().serialize_cdr(message, TOPICS[topic])
                writer.write(channels[topic], round(stamp * 1e9), data)
                counts[topic] += 1

            _write_inputs(recording, write)
            _write_estimate(estimator, write)
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        shutil.move(next(bag.glob("*.mcap")), out)
    return dict(counts)


def _write_inputs(recording: Path, write) -> None:
    for _, message in read_messages(recording):
        for measurement in to_measurements(message):
            ros = to_ros(measurement)
            if ros is not None:
                write(_INPUT_TOPICS[ros[0]], measurement.stamp, ros[1])


def _write_estimate(estimator, write) -> None:
    types = typestore().types
    trajectory = estimator.trajectory()
    if not trajectory:
        return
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
