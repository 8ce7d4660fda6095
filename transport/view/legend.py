"""The thesis's drawing scheme (3.3.3), in one place for every drawing of the map: the PNG
renderer, the ROS 2 markers and the Foxglove scene. Colours are RGBA in 0..1."""

from __future__ import annotations

GREEN = (0.17, 0.63, 0.17, 1.0)  # odometry nodes (keyframes), as arrows
TURQUOISE = (0.12, 0.78, 0.78, 1.0)  # static landmarks
PURPLE = (0.56, 0.27, 0.68, 1.0)  # moving landmarks (tracks)
YELLOW = (0.90, 0.76, 0.0, 1.0)  # odometry-odometry edges
ORANGE = (1.0, 0.55, 0.0, 0.6)  # odometry-static edges
RED = (0.84, 0.15, 0.16, 0.6)  # odometry-moving edges
WHITE = (1.0, 1.0, 1.0, 0.5)  # covariance ellipses
LABEL = (1.0, 1.0, 1.0, 1.0)
LIVE = (1.0, 1.0, 1.0, 0.9)  # live detections, not in the graph yet
MAX_ARROWS = 500  # keyframe arrows drawn over a long mission; the path keeps every keyframe


def thinned(keyframes: list) -> list:
    """At most MAX_ARROWS of `keyframes`, evenly."""
    return keyframes[:: max(1, -(-len(keyframes) // MAX_ARROWS))]
