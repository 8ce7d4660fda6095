"""The topological map (`asv.graph/1`) as a visualization_msgs/MarkerArray for RViz and
Foxglove, in the thesis's scheme (3.3.3): odometry nodes as green arrows joined by a yellow line,
static landmarks as turquoise and moving ones as purple spheres, orange (odometry-static) and red
(odometry-moving) edges, white 3-sigma covariance ellipses and text labels.

Each array begins with DELETEALL, so a landmark removed from the map (a merged duplicate, a
vessel that left) leaves the view too. The arrows are one LINE_LIST, thinned to at most
`MAX_ARROWS` over a long mission; the yellow line keeps every keyframe.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from transport.ros2.messages import ros_header, typestore
from transport.view.legend import (
    GREEN,
    ORANGE,
    PURPLE,
    RED,
    TURQUOISE,
    WHITE,
    YELLOW,
    thinned,
)

LANDMARK_DIAMETER = 1.5  # m
LANDMARK_TYPES = ("static_landmark", "moving_landmark")


def graph_markers(graph: dict):
    """MarkerArray of an `asv.graph/1` reply."""
    types = typestore().types
    odometry = [node for node in graph["nodes"] if node["type"] == "odometry"]
    landmarks = {node["id"]: node for node in graph["nodes"] if node["type"] in LANDMARK_TYPES}
    stamp = odometry[-1]["stamp"] if odometry else 0.0
    marker = _MarkerMaker(stamp, graph.get("frame_id", "map"))
    markers = [marker.delete_all()]
    if odometry:
        arrows = arrow_segments(thinned(odometry))
        markers.append(marker.lines("odometry_nodes", 0, 5, arrows, GREEN, 0.12))  # LINE_LIST
    if len(odometry) > 1:
        points = [node["position"] for node in odometry]
        markers.append(marker.lines("odometry_edges", 0, 4, points, YELLOW, 0.15))  # LINE_STRIP
    for node in landmarks.values():
        markers += marker.landmark(node)
    positions = {node["id"]: node["position"] for node in odometry}
    for edge_type, color in (("odometry-static", ORANGE), ("odometry-moving", RED)):
        segments = [
            point
            for edge in graph["edges"]
            if edge["type"] == edge_type and edge["from"] in positions and edge["to"] in landmarks
            for point in (positions[edge["from"]], landmarks[edge["to"]]["position"])
        ]
        if segments:
            markers.append(marker.lines(f"{edge_type}_edges", 0, 5, segments, color, 0.05))
    return types["visualization_msgs/msg/MarkerArray"](markers=markers)


def arrow_segments(keyframes: list[dict], length: float = 2.0, head: float = 0.6) -> np.ndarray:
    """Each keyframe's arrow along base_link's x (forward) as three segments, shaft and two
    barbs, for one LINE_LIST: one marker for all the arrows, not one each (an array of 500
    ARROW markers took longer to build than the rest of the map)."""
    positions = np.array([node["position"] for node in keyframes], dtype=float)
    rotations = Rotation.from_quat([node["quaternion_xyzw"] for node in keyframes])
    forward = rotations.apply([1.0, 0.0, 0.0])
    left = rotations.apply([0.0, 1.0, 0.0])
    tips = positions + length * forward
    back = tips - head * np.cos(0.45) * forward
    barbs = [back + side * head * np.sin(0.45) * left for side in (1.0, -1.0)]
    segments = np.stack([positions, tips, tips, barbs[0], tips, barbs[1]], axis=1)
    return segments.reshape(-1, 3)


class _MarkerMaker:
    """Markers of one array: one header, the unused fields empty."""

    def __init__(self, stamp: float, frame: str) -> None:
        types = self.types = typestore().types
        empty = np.zeros(0, np.uint8)
        # The same for every marker of the array (CDR copies them as it writes).
        self.shared = {
            "header": ros_header(stamp, frame),
            "lifetime": types["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),  # forever
            "frame_locked": False,
            "colors": [],
            "texture_resource": "",
            "texture": types["sensor_msgs/msg/CompressedImage"](
                header=ros_header(0.0, ""), format="", data=empty
            ),
            "uv_coordinates": [],
            "mesh_resource": "",
            "mesh_file": types["visualization_msgs/msg/MeshFile"](filename="", data=empty),
            "mesh_use_embedded_materials": False,
        }

    def make(self, ns: str, marker_id: int, kind: int, **fields):
        types = self.types
        defaults = {
            "action": 0,  # ADD
            "pose": _pose(types, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
            "scale": types["geometry_msgs/msg/Vector3"](1.0, 1.0, 1.0),
            "color": _color(types, WHITE),
            "points": [],
            "text": "",
        }
        defaults.update(fields)
        return types["visualization_msgs/msg/Marker"](
            ns=ns, id=marker_id, type=kind, **self.shared, **defaults
        )

    def delete_all(self):
        return self.make("", 0, 0, action=3)  # DELETEALL

    def lines(self, ns: str, marker_id: int, kind: int, points, color, width: float):
        point = self.types["geometry_msgs/msg/Point"]
        return self.make(
            ns,
            marker_id,
            kind,
            scale=self.types["geometry_msgs/msg/Vector3"](width, 0.0, 0.0),
            color=_color(self.types, color),
            points=[point(*map(float, p)) for p in points],
        )

    def landmark(self, node: dict) -> list:
        """The sphere, the covariance ellipse and the label of one landmark."""
        vector = self.types["geometry_msgs/msg/Vector3"]
        number = int(node["id"][1:])
        static = node["type"] == "static_landmark"
        position = node["position"]
        sphere = self.make(
            "static_landmarks" if static else "moving_landmarks",
            number,
            2,  # SPHERE
            pose=_pose(self.types, position, (0.0, 0.0, 0.0, 1.0)),
            scale=vector(LANDMARK_DIAMETER, LANDMARK_DIAMETER, LANDMARK_DIAMETER),
            color=_color(self.types, TURQUOISE if static else PURPLE),
        )
        label = self.make(
            "labels",
            number,
            9,  # TEXT_VIEW_FACING
            pose=_pose(self.types, np.add(position, (0.0, 0.0, 1.5)), (0.0, 0.0, 0.0, 1.0)),
            scale=vector(0.0, 0.0, 1.0),  # text height
            text=f"{node.get('class', '')} #{number}",
        )
        markers = [sphere, label]
        if node.get("ellipse") is not None:
            markers.append(self.ellipse(number, position, node["ellipse"]))
        return markers

    def ellipse(self, marker_id: int, position, ellipse: dict):
        """A flat CYLINDER on a map entry's horizontal ellipse (`views.ellipse`), turned to its
        major axis."""
        yaw = ellipse["angle_rad"]
        vector = self.types["geometry_msgs/msg/Vector3"]
        return self.make(
            "covariance",
            marker_id,
            3,  # CYLINDER
            pose=_pose(self.types, position, (0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2))),
            scale=vector(2 * ellipse["semi_major"], 2 * ellipse["semi_minor"], 0.05),
            color=_color(self.types, WHITE),
        )


def _pose(types, position, xyzw):
    x, y, z, w = map(float, xyzw)
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](*map(float, position)),
        orientation=types["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
    )


def _color(types, rgba):
    r, g, b, a = rgba
    return types["std_msgs/msg/ColorRGBA"](r=r, g=g, b=b, a=a)
