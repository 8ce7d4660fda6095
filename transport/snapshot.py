"""What the daemon serves and replay writes: pose, map and status as JSON-ready dicts."""

from __future__ import annotations

import numpy as np

from slam.estimator import Estimator, PoseEstimate
from transport.schema import PoseMsg


def pose_message(estimator: Estimator, estimate: PoseEstimate) -> PoseMsg:
    q = estimate.pose.rotation().toQuaternion()
    message = {
        "stamp": estimate.stamp,
        "position": estimate.position.tolist(),
        "quaternion_xyzw": [q.x(), q.y(), q.z(), q.w()],
        "velocity": np.asarray(estimate.velocity).tolist(),
        "covariance": estimate.covariance.tolist(),
        "keyframe": estimate.keyframe,
        "keyframe_stamp": estimator.keyframe_stamps[estimate.keyframe],
        "propagated": estimate.stamp > estimator.keyframe_stamps[estimate.keyframe],
    }
    frame = estimator.local_frame
    if frame is not None and estimator.status()["georeferenced"]:
        lat, lon, h = frame.to_wgs84(estimate.position)
        message["wgs84"] = {"latitude_deg": lat, "longitude_deg": lon, "altitude_m": h}
        message["utm"] = frame.to_utm(estimate.position)
    return PoseMsg.model_validate(message)


def map_snapshot(estimator: Estimator, include_trajectory: bool = False) -> dict:
    """The map (`asv.map/1`): datum, latest pose, and on request every keyframe's estimate."""
    latest = estimator.latest()
    frame = estimator.local_frame
    snapshot = {
        "schema": "asv.map/1",
        "frame_id": "map",
        "datum": None if frame is None else vars(frame.datum),
        "keyframes": estimator.num_keyframes,
        "pose": None
        if latest is None
        else pose_message(estimator, latest).model_dump(
            mode="json", by_alias=True, exclude_none=True
        ),
    }
    if include_trajectory:
        snapshot["trajectory"] = [
            [stamp, *pose.translation().tolist(), *_xyzw(pose)]
            for stamp, pose in estimator.trajectory()
        ]
    return snapshot


def _xyzw(pose) -> list[float]:
    q = pose.rotation().toQuaternion()
    return [q.x(), q.y(), q.z(), q.w()]
