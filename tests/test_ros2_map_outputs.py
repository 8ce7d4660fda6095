"""The map as ROS 2 sees it: tf2 transforms map -> odom -> base_link (odom continuous across a
correction) and the topological map as a MarkerArray in the thesis's colours."""

import numpy as np
import pytest

from transport.ros2.markers import graph_markers
from transport.ros2.messages import typestore
from transport.ros2.outputs import OUTPUT_TYPES, OdomFrame, encode_output, serialize
from transport.service.views import ellipse
from transport.view.legend import GREEN, MAX_ARROWS, ORANGE, PURPLE, RED, TURQUOISE
from transport.wire.schema import PoseMsg

STAMP = 1_760_000_000.0


def _pose(stamp: float, position, velocity=(2.0, 0.0, 0.0)) -> PoseMsg:
    return PoseMsg(
        stamp=stamp,
        position=position,
        quaternion_xyzw=(0.0, 0.0, 0.0, 1.0),
        velocity=velocity,
        covariance=np.eye(6).tolist(),
        keyframe=1,
        keyframe_stamp=stamp,
        propagated=False,
    )


def _transforms(payload: bytes):
    return typestore().deserialize_cdr(payload, OUTPUT_TYPES["tf"]).transforms


def _xyz(transform) -> np.ndarray:
    t = transform.transform.translation
    return np.array([t.x, t.y, t.z])


def test_odom_moves_continuously_and_map_to_odom_takes_the_correction():
    odom = OdomFrame()
    first = _transforms(encode_output(_pose(STAMP, (10.0, 5.0, 0.0)), "tf", odom))
    np.testing.assert_allclose(_xyz(first[0]), 0.0)  # odom starts on map
    # 0.5 s at 2 m/s east, while a GPS fix moved the estimate 3 m north.
    second = _transforms(encode_output(_pose(STAMP + 0.5, (11.0, 8.0, 0.0)), "tf", odom))
    np.testing.assert_allclose(_xyz(second[1]), [11.0, 5.0, 0.0])  # dead-reckoned
    np.testing.assert_allclose(_xyz(second[0]), [0.0, 3.0, 0.0])  # the correction
    np.testing.assert_allclose(_xyz(second[0]) + _xyz(second[1]), [11.0, 8.0, 0.0])
    # A pose that is not newer (a re-sent prediction) does not move odom.
    again = _transforms(encode_output(_pose(STAMP + 0.5, (11.0, 8.0, 0.0)), "tf", odom))
    np.testing.assert_allclose(_xyz(again[1]), [11.0, 5.0, 0.0])


def _graph(keyframes: int = 3) -> dict:
    nodes = [
        {
            "id": f"x{k}",
            "type": "odometry",
            "stamp": STAMP + k,
            "position": [2.0 * k, 0.0, 0.0],
            "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0],
        }
        for k in range(keyframes)
    ]
    covariance = [[4.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    nodes += [
        {
            "id": "l7",
            "type": "static_landmark",
            "class": "buoy",
            "position": [5.0, 9.0, 0.0],
            "covariance": covariance,
            "ellipse": ellipse(covariance),
        },
        {
            "id": "l9",
            "type": "moving_landmark",
            "class": "vessel",
            "position": [1.0, -9.0, 0.0],
            "covariance": covariance,
            "ellipse": ellipse(covariance),
        },
    ]
    edges = [
        {"from": f"x{k}", "to": f"x{k + 1}", "type": "odometry-odometry"}
        for k in range(keyframes - 1)
    ]
    edges += [
        {"from": "x0", "to": "l7", "type": "odometry-static"},
        {"from": "x2", "to": "l7", "type": "odometry-static"},
        {"from": "x1", "to": "l9", "type": "odometry-moving"},
    ]
    return {"schema": "asv.graph/1", "frame_id": "map", "nodes": nodes, "edges": edges}


def _by_ns(graph: dict) -> dict:
    payload = serialize(graph_markers(graph), "markers")  # through CDR, as a subscriber gets it
    markers = typestore().deserialize_cdr(payload, OUTPUT_TYPES["markers"]).markers
    assert markers[0].action == 3
    grouped: dict = {}
    for marker in markers[1:]:
        grouped.setdefault(marker.ns, []).append(marker)
    return grouped


def _rgba(marker):
    return pytest.approx((marker.color.r, marker.color.g, marker.color.b, marker.color.a))


def test_markers_draw_the_topological_map_in_the_thesis_colours():
    markers = _by_ns(_graph())
    (arrows,) = markers["odometry_nodes"]
    assert arrows.type == 5 and len(arrows.points) == 3 * 6  # LINE_LIST: shaft, two barbs
    assert (arrows.points[1].x, arrows.points[1].y) == pytest.approx((2.0, 0.0))  # x forward
    assert _rgba(arrows) == GREEN
    assert len(markers["odometry_edges"][0].points) == 3
    (static,) = markers["static_landmarks"]
    (moving,) = markers["moving_landmarks"]
    assert (static.id, moving.id) == (7, 9)
    assert _rgba(static) == TURQUOISE and _rgba(moving) == PURPLE
    (orange,) = markers["odometry-static_edges"]
    (red,) = markers["odometry-moving_edges"]
    assert _rgba(orange) == ORANGE and _rgba(red) == RED
    assert len(orange.points) == 4 and len(red.points) == 2  # LINE_LIST: two per edge
    assert (red.points[1].x, red.points[1].y) == (1.0, -9.0)
    assert sorted(m.text for m in markers["labels"]) == ["buoy #7", "vessel #9"]


def test_a_covariance_ellipse_is_three_sigma_along_its_axes():
    ellipse = _by_ns(_graph())["covariance"][0]
    assert (ellipse.scale.x, ellipse.scale.y) == pytest.approx((12.0, 6.0))  # 2 * 3 * sigma
    assert abs(ellipse.pose.orientation.z) == pytest.approx(0.0, abs=1e-12)  # major axis east


def test_a_long_mission_thins_its_arrows_not_its_path():
    markers = _by_ns(_graph(keyframes=1203))
    assert len(markers["odometry_nodes"][0].points) <= 6 * MAX_ARROWS
    assert len(markers["odometry_edges"][0].points) == 1203
