"""The live view: a Foxglove WebSocket server (foxglove-sdk) beside the daemon, which Foxglove
opens at `ws://HOST:PORT` ("Open connection" -> Foxglove WebSocket), and/or the same channels
recorded as MCAP by the daemon as it runs (which Foxglove opens as a file).

Channels, all in the `map` frame (ENU at the datum) unless said:
- /slam/scene (foxglove.SceneUpdate): the map in the thesis's colours: static landmarks
  turquoise and tracks purple (with their velocity as an arrow), each with its horizontal
  3-sigma covariance ellipse (white, flat) and a label; the keyframes' path yellow with green
  arrows; live detections (not yet in the graph) as small white spheres. Replaced whole on each
  update (a deletion of all, then the entities).
- /slam/pose (foxglove.PoseInFrame): base_link in map at `pose_rate`;
- /tf (foxglove.FrameTransforms): map -> base_link, so the 3-D panel can follow the vessel;
- /slam/fix (foxglove.LocationFix): the fused position for the map panel, once georeferenced;
- /slam/diagnostics (foxglove.Log): each refusal, a warning with its key and reason;
- /slam/status (JSON): the daemon's `asv.status/1`.

Logging on a channel nobody subscribes to costs nothing; the daemon calls these from its worker
thread, and the SDK's server runs on its own threads.
"""

from __future__ import annotations

import logging
from pathlib import Path

import foxglove
import numpy as np
from foxglove import channels
from foxglove import messages as fm

from transport.view import legend
from transport.wire import strict_json
from transport.wire.schema import PoseMsg

log = logging.getLogger(__name__)

# The thesis's legend (transport.view.legend), by what each colour draws here.
COLORS = {
    "odometry": legend.GREEN,
    "static": legend.TURQUOISE,
    "moving": legend.PURPLE,
    "path": legend.YELLOW,
    "ellipse": legend.WHITE,
    "live": legend.LIVE,
    "label": legend.LABEL,
}
LOG_LEVELS = {"warning": fm.LogLevel.Warning, "error": fm.LogLevel.Error}


class LiveView:
    """The view's channels, served on a Foxglove WebSocket (`port`, 0 for a free one) and/or
    recorded as MCAP (`mcap`, a file that must not exist yet); `close` stops both."""

    def __init__(self, host: str, port: int | None, name: str, mcap: Path | None = None) -> None:
        self.context = foxglove.Context()  # its own: nothing else in the process logs into it
        context = self.context
        self.server = self.url = self.recorder = None
        if port is not None:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=context)
            self.url = f"ws://{host}:{self.server.port}"
            log.info("Foxglove live view on %s", self.url)
        if mcap is not None:
            self.recorder = foxglove.open_mcap(mcap, context=context)
            log.info("recording the live view to %s", mcap)
        self.scene = channels.SceneUpdateChannel("/slam/scene", context=context)
        self.pose = channels.PoseInFrameChannel("/slam/pose", context=context)
        self.transforms = channels.FrameTransformsChannel("/tf", context=context)
        self.fix = channels.LocationFixChannel("/slam/fix", context=context)
        self.diagnostics = channels.LogChannel("/slam/diagnostics", context=context)
        self.status = foxglove.Channel("/slam/status", message_encoding="json", context=context)

    def put_pose(self, pose: PoseMsg) -> None:
        stamp = _timestamp(pose.stamp)
        in_map = _pose(pose.position, pose.quaternion_xyzw)
        log_time = _nanoseconds(pose.stamp)
        self.pose.log(
            fm.PoseInFrame(timestamp=stamp, frame_id="map", pose=in_map), log_time=log_time
        )
        transform = fm.FrameTransform(
            timestamp=stamp,
            parent_frame_id="map",
            child_frame_id="base_link",
            translation=fm.Vector3(**dict(zip("xyz", map(float, pose.position), strict=True))),
            rotation=_quaternion(pose.quaternion_xyzw),
        )
        self.transforms.log(fm.FrameTransforms(transforms=[transform]), log_time=log_time)
        if pose.wgs84 is not None:
            covariance = np.asarray(pose.covariance, dtype=float)[:3, :3]  # ENU, as ours
            fix = fm.LocationFix(
                timestamp=stamp,
                frame_id="base_link",
                latitude=pose.wgs84["latitude_deg"],
                longitude=pose.wgs84["longitude_deg"],
                altitude=pose.wgs84["altitude_m"],
                position_covariance=covariance.ravel().tolist(),
                position_covariance_type=fm.LocationFixPositionCovarianceType.Known,
            )
            self.fix.log(fix, log_time=log_time)

    def put_scene(self, stamp: float, graph: dict | None, landmarks: list, live: list) -> None:
        update = scene_update(stamp, graph, landmarks, live)
        self.scene.log(update, log_time=_nanoseconds(stamp))

    def put_diagnostic(self, diagnostic: dict) -> None:
        message = f"{diagnostic['key']}: {diagnostic['reason']}: {diagnostic.get('detail', '')}"
        level = LOG_LEVELS.get(diagnostic.get("severity", "warning"), fm.LogLevel.Warning)
        entry = fm.Log(
            timestamp=_timestamp(diagnostic["stamp"]), level=level, message=message, name="slam"
        )
        self.diagnostics.log(entry, log_time=_nanoseconds(diagnostic["stamp"]))

    def put_status(self, status: dict) -> None:
        self.status.log(strict_json.dumps(status).encode())

    def close(self) -> None:
        if self.server is not None:
            self.server.stop()
        if self.recorder is not None:
            self.recorder.close()


def scene_update(stamp: float, graph: dict | None, landmarks: list, live: list) -> fm.SceneUpdate:
    """The whole scene: the graph's path (when there is one), the landmarks (map entries: id,
    class, state, position, covariance, velocity) and the live detections, after a deletion
    of all that was there."""
    timestamp = _timestamp(stamp)
    entities = [_landmark(timestamp, entry) for entry in landmarks]
    entities += [_live(timestamp, number, entry) for number, entry in enumerate(live)]
    if graph is not None:
        entities.append(_path(timestamp, graph))
    deletion = fm.SceneEntityDeletion(timestamp=timestamp, type=fm.SceneEntityDeletionType.All)
    return fm.SceneUpdate(deletions=[deletion], entities=entities)


def _nanoseconds(stamp: float) -> int:
    return round(stamp * 1e9)


def _timestamp(stamp: float) -> fm.Timestamp:
    sec = int(np.floor(stamp))
    return fm.Timestamp(sec, min(round((stamp - sec) * 1e9), 999_999_999))


def _color(kind: str) -> fm.Color:
    r, g, b, a = COLORS[kind]
    return fm.Color(r=r, g=g, b=b, a=a)


def _quaternion(xyzw) -> fm.Quaternion:
    x, y, z, w = map(float, xyzw)
    return fm.Quaternion(x=x, y=y, z=z, w=w)


def _pose(position, xyzw=(0.0, 0.0, 0.0, 1.0), lift: float = 0.0) -> fm.Pose:
    x, y, z = map(float, position)
    return fm.Pose(position=fm.Vector3(x=x, y=y, z=z + lift), orientation=_quaternion(xyzw))


def _landmark(timestamp, entry: dict) -> fm.SceneEntity:
    """A sphere, the 3-sigma ellipse (a flat sphere on its axes), a label; a track's velocity
    as an arrow of 5 s of motion."""
    state = "static" if entry["state"] == "static" else "moving"
    position = entry["position"]
    axes = entry["ellipse"]  # the entry's own, as every map reply carries it
    yaw = axes["angle_rad"]
    ellipse = fm.SpherePrimitive(
        pose=_pose(position, (0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2))),
        size=fm.Vector3(x=2 * axes["semi_major"], y=2 * axes["semi_minor"], z=0.05),
        color=_color("ellipse"),
    )
    body = fm.SpherePrimitive(
        pose=_pose(position), size=fm.Vector3(x=1.5, y=1.5, z=1.5), color=_color(state)
    )
    label = fm.TextPrimitive(
        pose=_pose(position, lift=1.8),
        billboard=True,
        font_size=14.0,
        scale_invariant=True,
        color=_color("label"),
        text=f"{entry['class']} #{entry['id']}",
    )
    arrows = []
    velocity = np.asarray(entry.get("velocity") or (0.0, 0.0, 0.0), dtype=float)
    speed = float(np.linalg.norm(velocity[:2]))
    if state == "moving" and speed > 0.1:
        heading = float(np.arctan2(velocity[1], velocity[0]))
        arrows.append(
            fm.ArrowPrimitive(
                pose=_pose(position, (0.0, 0.0, np.sin(heading / 2), np.cos(heading / 2))),
                shaft_length=5.0 * speed,
                shaft_diameter=0.3,
                head_length=1.0,
                head_diameter=0.8,
                color=_color("moving"),
            )
        )
    return fm.SceneEntity(
        timestamp=timestamp,
        frame_id="map",
        id=f"landmark/{entry['id']}",
        metadata=[fm.KeyValuePair(key="state", value=entry["state"])],
        spheres=[body, ellipse],
        texts=[label],
        arrows=arrows,
    )


def _live(timestamp, number: int, entry: dict) -> fm.SceneEntity:
    return fm.SceneEntity(
        timestamp=timestamp,
        frame_id="map",
        id=f"live/{number}",
        spheres=[
            fm.SpherePrimitive(
                pose=_pose(entry["position"]),
                size=fm.Vector3(x=0.8, y=0.8, z=0.8),
                color=_color("live"),
            )
        ],
    )


def _path(timestamp, graph: dict) -> fm.SceneEntity:
    """The keyframes: a yellow line through all, green arrows along base_link's x (thinned)."""
    keyframes = [node for node in graph["nodes"] if node["type"] == "odometry"]
    points = [fm.Point3(**dict(zip("xyz", node["position"], strict=True))) for node in keyframes]
    line = fm.LinePrimitive(
        type=fm.LinePrimitiveLineType.LineStrip,
        thickness=0.15,
        points=points,
        color=_color("path"),
    )
    arrows = [
        fm.ArrowPrimitive(
            pose=_pose(node["position"], node["quaternion_xyzw"]),
            shaft_length=1.4,
            shaft_diameter=0.15,
            head_length=0.6,
            head_diameter=0.4,
            color=_color("odometry"),
        )
        for node in legend.thinned(keyframes)
    ]
    return fm.SceneEntity(
        timestamp=timestamp,
        frame_id="map",
        id="keyframes",
        lines=[line] if len(points) > 1 else [],
        arrows=arrows,
    )
