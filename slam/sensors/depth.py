"""Depth sounder (echo sounder, NMEA DPT/DBT): each sounding attached to the keyframe at its
capture time and placed on the smoothed trajectory, so the map serves a bathymetry track that
moves with every correction of the poses. Soundings constrain no pose (no chart here)."""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from slam.config import SlamConfig
from slam.evaluation import interpolate_poses
from slam.measurements import spec
from slam.sensors.base import Context, Sensor
from slam.validation import NOT_INITIALIZED, UNKNOWN_FRAME, Refusal


@dataclass(frozen=True)
class DepthSounding:
    """Water depth below the transducer `frame_id` (its beam along the frame's -z axis).

    depth_m: range from the transducer to the bottom, m; sigma_m: its 1-sigma, m, if known.
    """

    stamp: float
    frame_id: str
    depth_m: float = spec(gt=0, le=12000)
    sigma_m: float | None = spec(None, gt=0, le=100)


def validate(config: SlamConfig, sounding: DepthSounding) -> None:
    known = set(config.vessel.frames) | {config.vessel.base_frame}
    if sounding.frame_id not in known:
        raise Refusal(UNKNOWN_FRAME, f"frame {sounding.frame_id!r} is not among {sorted(known)}")


class DepthSensor(Sensor):
    makes_keyframes = False  # a passive layer: soundings never change the graph

    def __init__(self, config: SlamConfig, frames: dict[str, gtsam.Pose3], graph) -> None:
        super().__init__(config, frames, graph)
        # (keyframe at or before it, sounding): processed in capture order, after anything at
        # its stamp that makes keyframes (its rank is the last), so the newest keyframe is it.
        self.soundings: list[tuple[int, DepthSounding]] = []

    def process(self, sounding: DepthSounding, context: Context) -> None:
        if not context.initialized:
            raise Refusal(NOT_INITIALIZED, "no keyframe yet to attach the sounding to")
        self.soundings.append((context.keyframe, sounding))
        context.ledger.accept(sounding)

    def map_layers(self, trajectory: list[tuple[float, gtsam.Pose3]]) -> dict[str, list]:
        if not self.soundings or not trajectory:
            return {}
        stamps = np.array([stamp for stamp, _ in trajectory])
        query = np.array([sounding.stamp for _, sounding in self.soundings])
        positions, rotations = interpolate_poses(stamps, [pose for _, pose in trajectory], query)
        layer = []
        for (keyframe, sounding), position, rotation in zip(
            self.soundings, positions, rotations, strict=True
        ):
            mount = self.frames[sounding.frame_id]
            pose = gtsam.Pose3(gtsam.Rot3(rotation.as_matrix()), position)
            transducer = pose.transformFrom(mount.translation())
            bottom = pose.transformFrom(mount.transformFrom(np.array([0, 0, -sounding.depth_m])))
            layer.append(
                {
                    "stamp": sounding.stamp,
                    "keyframe": keyframe,
                    "depth_m": sounding.depth_m,
                    "sigma_m": sounding.sigma_m,
                    "transducer": transducer.tolist(),
                    "bottom": bottom.tolist(),
                }
            )
        return {"soundings": layer}
