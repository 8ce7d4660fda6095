"""Simulated detectors: standardized feature arrays from the world's objects, with the defects of
real ones (range-dependent noise, misses, occlusion, dropouts, misclassification, late delivery)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from frontends.sim.scenario import DetectorSim, Scenario
from slam.config import SlamConfig
from slam.measurements import Feature, FeatureArray


@dataclass(frozen=True)
class DetectionTruth:
    """Which world object each feature of a frame really is (None: a false detection)."""

    detector: str
    stamp: float
    object_ids: tuple[str | None, ...]


@dataclass(frozen=True)
class Blockers:
    """The objects that may hide others in one frame: footprint centres (map xy, m), radii,
    heights above the water (m)."""

    ids: np.ndarray
    centers: np.ndarray
    radii: np.ndarray
    heights: np.ndarray

    def hide(
        self, sensor: np.ndarray, target: np.ndarray, target_id: str, target_height: float
    ) -> bool:
        """Line of sight sensor -> target crosses the footprint (a circle) of another object at
        least as tall: a low pontoon does not hide the boats moored along it, a ship hides the
        dock behind it."""
        ray = target[:2] - sensor[:2]
        length = float(np.linalg.norm(ray))
        if length < 1e-6:
            return False
        direction = ray / length
        center = self.centers - sensor[:2]
        along = center @ direction
        across = np.abs(center[:, 0] * direction[1] - center[:, 1] * direction[0])
        hit = (along > 0.0) & (along < length - self.radii) & (across < self.radii)
        tall = self.heights >= target_height
        return bool((hit & tall & (self.ids != target_id)).any())


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross's axis handling costs 50 us a call; a 1,000-buoy survey makes hundreds of
    # thousands of them.
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


class DetectorSimulator:
    def __init__(self, scenario: Scenario, vessel: SlamConfig, trajectory, rng) -> None:
        self.scenario = scenario
        self.vessel = vessel
        self.trajectory = trajectory
        self.rng = rng
        # Every object's motion and footprint as arrays, once: a field may hold thousands.
        objects = scenario.objects
        self._positions = np.array([o.position for o in objects]).reshape(-1, 3)
        self._velocities = np.array([o.velocity for o in objects]).reshape(-1, 3)
        self._moving_from = np.array([o.moving_from for o in objects])
        self._ids = np.array([o.id for o in objects], dtype=object)
        self._radii = np.array([o.radius for o in objects])
        self._heights = np.array([o.height for o in objects])
        self._largest_radius = float(self._radii.max(initial=0.0))

    def run(self) -> tuple[list[tuple[float, FeatureArray]], list[DetectionTruth]]:
        """(arrival time, feature array) pairs and the truth behind each array."""
        arrays, truths = [], []
        for name, sim in self.scenario.detectors.items():
            if not sim.enabled or name not in self.vessel.detectors:
                continue
            for arrival, array, truth in self._detector(name, sim):
                arrays.append((arrival, array))
                truths.append(truth)
        return arrays, truths

    def _detector(self, name: str, sim: DetectorSim):
        frame_id = self.vessel.detectors[name].frame_id
        mount = self.vessel.vessel.frames[frame_id]
        lever = np.array(mount.translation)
        mount_rotation = Rotation.from_quat(mount.rotation_xyzw).as_matrix()
        times = np.arange(0.5 / sim.rate, self.scenario.duration, 1.0 / sim.rate)
        truth = self.trajectory.state(times)
        start = self.scenario.start_time
        for i, t in enumerate(times):
            if any(o.start <= t < o.start + o.duration for o in sim.dropouts):
                continue
            rotation = truth.rotation[i] @ mount_rotation  # sensor -> map
            sensor = truth.position[i] + truth.rotation[i] @ lever
            features, ids = self._frame(name, sim, t, sensor, rotation, truth.rotation[i])
            stamp = float(start + t)
            delay = sim.latency + sum(
                late.delay
                for late in self.scenario.late_detections
                if late.detector == name and abs(late.start - t) < 0.5 / sim.rate
            )
            yield (
                stamp + delay,
                FeatureArray(stamp, name, frame_id, tuple(features)),
                DetectionTruth(name, stamp, tuple(ids)),
            )

    def _in_range(self, t: float, sensor: np.ndarray, reach: float) -> tuple[list, Blockers]:
        """Objects within `reach` of the sensor at `t`, and as blockers (vectorised: a field may
        hold thousands)."""
        objects = self.scenario.objects
        moved = np.clip(t - self._moving_from, 0.0, None)[:, None]
        here = self._positions + self._velocities * moved
        near = np.flatnonzero(np.linalg.norm(here[:, :2] - sensor[:2], axis=1) <= reach)
        return [objects[i] for i in near], Blockers(
            self._ids[near], here[near, :2], self._radii[near], self._heights[near]
        )

    def _frame(self, name, sim, t, sensor, rotation, body_rotation):
        features, ids = [], []
        # Occluders are looked for among the objects in range (plus the size of the largest).
        near, self._blockers = self._in_range(t, sensor, sim.range + self._largest_radius)
        for obj in near:
            if obj.object_class not in sim.classes:
                continue
            target = np.array(obj.position_at(t))
            feature = self._detect(
                sim, obj.object_class, target, sensor, rotation, body_rotation, obj, t
            )
            if feature is not None:
                features.append(feature)
                ids.append(obj.id)
        for false in self.scenario.false_detections:
            frames = 1.0 / sim.rate
            if false.detector == name and false.start <= t < false.start + false.count * frames:
                source = next(o for o in self.scenario.objects if o.id == false.object_id)
                target = np.array(source.position_at(t)) + np.array(false.offset)
                feature = self._detect(
                    sim,
                    false.as_class,
                    target,
                    sensor,
                    rotation,
                    body_rotation,
                    None,
                    t,
                    always=True,
                )
                if feature is not None:
                    features.append(feature)
                    ids.append(None)
        return features, ids

    def _detect(
        self,
        sim,
        object_class,
        target,
        sensor,
        rotation,
        body_rotation,
        obj,
        t,
        always: bool = False,
    ) -> Feature | None:
        offset = target - sensor
        distance = float(np.linalg.norm(offset))
        if distance > sim.range or distance < 1.0:
            return None
        forward = body_rotation[:, 0]
        bearing = np.degrees(
            np.arctan2(forward[0] * offset[1] - forward[1] * offset[0], forward[:2] @ offset[:2])
        )
        if abs(bearing) > sim.fov_deg / 2:
            return None
        if obj is not None and self._blockers.hide(sensor, target, obj.id, obj.height):
            return None
        if not always and self.rng.random() < sim.miss_probability:
            return None
        growth = sim.sigma_per_meter * distance
        along, across = sim.sigma_along + growth, sim.sigma_across + growth
        direction = offset / distance
        helper = np.array([0.0, 0.0, 1.0]) if abs(direction[2]) < 0.9 else np.array([1.0, 0, 0])
        side = _cross(direction, helper)
        side /= np.linalg.norm(side)
        up = _cross(direction, side)
        axes = np.column_stack([direction, side, up])
        covariance_map = axes @ np.diag([along**2, across**2, across**2]) @ axes.T
        noisy = target + axes @ (self.rng.normal(size=3) * np.array([along, across, across]))
        position = rotation.T @ (noisy - sensor)
        covariance = rotation.T @ covariance_map @ rotation
        track_id = f"trk-{obj.id}" if (sim.track_ids and obj is not None) else None
        extent = None if obj is None else np.array([obj.length, obj.width, obj.height])
        return Feature(
            object_class,
            position,
            0.5 * (covariance + covariance.T),
            0.9,
            track_id=track_id,
            extent=extent,
        )
