"""What a detector front-end takes from the vessel's pose (the daemon's, over Zenoh): its sensor's
roll and pitch, to level a cloud; the ego-motion between a cloud and an image; and the recent
clouds to pair an image with."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence

import numpy as np
from scipy.spatial.transform import Rotation


def sensor_attitude(
    base_xyzw: Sequence[float] | None, mount_xyzw: Sequence[float], fallback: tuple[float, float]
) -> tuple[float, float]:
    """Roll and pitch (rad) of a sensor in ENU from base_link's orientation in the map and the
    sensor's mount; `fallback` without a pose."""
    if base_xyzw is None:
        return fallback
    roll, pitch, _ = (Rotation.from_quat(base_xyzw) * Rotation.from_quat(mount_xyzw)).as_euler(
        "xyz"
    )
    return float(roll), float(pitch)


def ego_motion(
    base_xyzw: Sequence[float] | None,
    velocity: Sequence[float] | None,
    mount_xyzw: Sequence[float],
) -> Callable[[float, float], np.ndarray]:
    """The sensor's constant-velocity motion (4x4, sensor frame) between two times (s since
    epoch), from base_link's orientation and velocity (m/s, map); identity without a pose."""

    def motion(t_from: float, t_to: float) -> np.ndarray:
        transform = np.eye(4)
        if base_xyzw is not None:
            base = Rotation.from_quat(base_xyzw).as_matrix()
            mount = Rotation.from_quat(mount_xyzw).as_matrix()
            velocity_sensor = (base @ mount).T @ np.asarray(velocity, dtype=float)
            transform[:3, 3] = -velocity_sensor * (t_to - t_from)
        return transform

    return motion


class CloudHistory:
    """Recent LiDAR clouds, for the one nearest in time to each image."""

    def __init__(self, keep: int = 20) -> None:
        self.clouds: deque[tuple[float, np.ndarray]] = deque(maxlen=keep)

    def add(self, stamp: float, points: np.ndarray) -> None:
        self.clouds.append((stamp, points))

    @property
    def newest(self) -> float:
        """Capture time of the newest cloud (-inf when there is none)."""
        return self.clouds[-1][0] if self.clouds else -np.inf

    def nearest(self, stamp: float) -> tuple[float, np.ndarray] | None:
        if not self.clouds:
            return None
        return min(self.clouds, key=lambda cloud: abs(cloud[0] - stamp))
