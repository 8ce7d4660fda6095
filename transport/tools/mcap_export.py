"""`slam export`: a recording and its estimate as one MCAP file that Foxglove (or any MCAP
reader) opens: ROS 2 channels with their message definitions (ros2msg schemas, CDR messages),
written with rosbags' rosbag2 writer in its MCAP storage.

- /gps/fix (sensor_msgs/NavSatFix), /imu/data (sensor_msgs/Imu): the recording's inputs;
- /slam/pose (geometry_msgs/PoseStamped): each keyframe's smoothed pose in `map`;
- /slam/path (nav_msgs/Path): the whole smoothed trajectory, at the end;
- /slam/map (visualization_msgs/MarkerArray): static landmarks (turquoise) and tracks
  (purple), each a sphere as wide as its 3-sigma horizontal extent, labelled class and id;
- /slam/diagnostics (diagnostic_msgs/DiagnosticArray): each refusal, at its capture time.
"""

from __future__ import annotations

import shutil
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

from slam.config import SlamConfig
from transport.ros2.messages import ros_header, to_ros, typestore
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
STATIC_COLOR, MOVING_COLOR = (0.25, 0.88, 0.82, 0.8), (0.63, 0.13, 0.94, 0.8)  # thesis 3.4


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
    write("/slam/map", end, _markers(estimator, end))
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


def _markers(estimator, stamp: float):
    types = typestore().types
    marker_type, color_type = (
        types["visualization_msgs/msg/Marker"],
        types["std_msgs/msg/ColorRGBA"],
    )
    vector, point = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Point"]
    quaternion = types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    mapped = estimator.mapped_landmarks()
    markers = []
    for landmark in estimator.landmarks.live():
        if landmark.id in mapped:
            position, covariance, color = *mapped[landmark.id], STATIC_COLOR
        elif landmark.state == "moving":
            state, full = estimator.landmarks.track_at(landmark, stamp)
            position, covariance, color = state[:3], full[:3, :3], MOVING_COLOR
        else:
            continue
        extent = 6.0 * float(np.sqrt(np.max(np.linalg.eigvalsh(covariance[:2, :2]))))
        pose = types["geometry_msgs/msg/Pose"](position=point(*position), orientation=quaternion)
        for kind, scale, text in (
            (marker_type.SPHERE, vector(extent, extent, max(extent / 4, 0.2)), ""),
            (
                marker_type.TEXT_VIEW_FACING,
                vector(0.0, 0.0, 1.5),
                f"{landmark.object_class} {landmark.id}",
            ),
        ):
            markers.append(
                marker_type(
                    header=ros_header(stamp, "map"),
                    ns="landmarks" if not text else "labels",
                    id=landmark.id,
                    type=kind,
                    action=marker_type.ADD,
                    pose=pose,
                    scale=scale,
                    color=color_type(*color) if not text else color_type(1.0, 1.0, 1.0, 1.0),
                    lifetime=types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
                    frame_locked=False,
                    points=[],
                    colors=[],
                    texture_resource="",
                    texture=types["sensor_msgs/msg/CompressedImage"](
                        header=ros_header(stamp, "map"), format="", data=np.zeros(0, np.uint8)
                    ),
                    uv_coordinates=[],
                    text=text,
                    mesh_resource="",
                    mesh_file=types["visualization_msgs/msg/MeshFile"](
                        filename="", data=np.zeros(0, np.uint8)
                    ),
                    mesh_use_embedded_materials=False,
                )
            )
    return types["visualization_msgs/msg/MarkerArray"](markers=markers)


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
