"""What the map, pose and obstacle queries read: the estimator itself (replay) and its results
served beside it (`slam.live.LiveMap`, in the daemon) both are one."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from slam.geodesy import LocalFrame
from slam.landmarks import LandmarkBook
from slam.placement import LiveDetection, PoseEstimate
from slam.sensors.ais import AisIdentities, AisTargets


class MapView(Protocol):
    landmarks: LandmarkBook
    ais_targets: AisTargets
    identities: AisIdentities

    @property
    def local_frame(self) -> LocalFrame | None: ...

    @property
    def georeferenced(self) -> bool: ...

    @property
    def num_keyframes(self) -> int: ...

    @property
    def newest_stamp(self) -> float: ...

    def keyframe_time(self, index: int) -> float:
        """Capture time (s since epoch) of keyframe `index` (at least the latest one's)."""
        ...

    def latest(self) -> PoseEstimate | None: ...

    def predict(self, stamp: float) -> PoseEstimate | None: ...

    def mapped_landmarks(self) -> dict[int, tuple[np.ndarray, np.ndarray]]: ...

    def live_detections(self) -> list[LiveDetection]: ...
