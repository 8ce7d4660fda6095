"""Synthetic LiDAR scans of the simulated harbor, ray-cast with open3d against dock meshes and a
wavy water surface, with the beam pattern of a Velodyne VLP-16 or an Ouster OS1-128."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from frontends.sim.scenario import WorldObject

WATER = -1  # label of points on the water surface


@dataclass(frozen=True)
class LidarModel:
    name: str
    rings: int
    elevation_min_deg: float
    elevation_max_deg: float
    azimuth_steps: int
    max_range: float
    range_sigma: float  # m, the sensor's own noise


VLP16 = LidarModel("VLP-16", 16, -15.0, 15.0, 1800, 100.0, 0.03)
OS1_128 = LidarModel("OS1-128", 128, -22.5, 22.5, 1024, 200.0, 0.05)


Box = tuple[np.ndarray, np.ndarray]  # centre in the object frame, size (m)


@dataclass(frozen=True)
class Solid:
    """Something a LiDAR sees: boxes in its own frame, placed at `position` (map, m) turned by
    `yaw` (rad)."""

    boxes: tuple[Box, ...]
    position: np.ndarray
    yaw: float


def dock_parts(obj: WorldObject) -> list[Box]:
    """Boxes of a dock's shape: T, U, L or straight.

    The object's position is the center of its footprint's bounding box, as a detector sees it.
    """
    length, width, height = obj.length, obj.width, obj.height + 0.5  # 0.5 m below the waterline
    return dock_boxes(obj.object_class, length, width, height, min(2.0, width / 3))


def dock_boxes(object_class: str, length: float, width: float, height: float, arm: float):
    """A dock's boxes, `height` from its keel (0.5 m under water) to its deck, arms `arm` wide."""
    z = height / 2 - 0.5
    if object_class == "dock_t":
        # Stem along x, cross-bar at the +x end.
        return [
            (np.array([-arm / 2, 0, z]), np.array([length - arm, arm, height])),
            (np.array([length / 2 - arm / 2, 0, z]), np.array([arm, width, height])),
        ]
    if object_class == "dock_u":
        # Two arms along x and the base at -x.
        return [
            (np.array([0, width / 2 - arm / 2, z]), np.array([length, arm, height])),
            (np.array([0, -width / 2 + arm / 2, z]), np.array([length, arm, height])),
            (np.array([-length / 2 + arm / 2, 0, z]), np.array([arm, width, height])),
        ]
    if object_class == "dock_l":
        # One arm along x at +y, the foot across at -x.
        return [
            (np.array([0, width / 2 - arm / 2, z]), np.array([length, arm, height])),
            (np.array([-length / 2 + arm / 2, 0, z]), np.array([arm, width, height])),
        ]
    return [(np.array([0, 0, z]), np.array([length, width, height]))]


def _box_mesh(center: np.ndarray, size: np.ndarray, yaw: float, offset: np.ndarray):
    box = o3d.geometry.TriangleMesh.create_box(*size)
    box.translate(-size / 2 + center)
    rotation = o3d.geometry.get_rotation_matrix_from_xyz((0.0, 0.0, yaw))
    box.rotate(rotation, center=(0.0, 0.0, 0.0))
    box.translate(offset)
    return o3d.t.geometry.TriangleMesh.from_legacy(box)


def _water_mesh(center: np.ndarray, half: float, amplitude: float, wavelength: float, phase: float):
    steps = 80
    xs = np.linspace(center[0] - half, center[0] + half, steps)
    ys = np.linspace(center[1] - half, center[1] + half, steps)
    gx, gy = np.meshgrid(xs, ys)
    gz = amplitude * np.sin(2 * np.pi * (gx + 0.6 * gy) / wavelength + phase)
    vertices = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])
    index = np.arange(steps * steps).reshape(steps, steps)
    a, b, c, d = index[:-1, :-1], index[:-1, 1:], index[1:, :-1], index[1:, 1:]
    triangles = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)]
    )
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(vertices.astype(np.float32))
    mesh.triangle.indices = o3d.core.Tensor(triangles.astype(np.int32))
    return mesh


class HarborScanner:
    """Scans of the docks (and water) of a scenario from any sensor pose."""

    def __init__(
        self,
        objects: list[WorldObject],
        model: LidarModel = OS1_128,
        wave_amplitude: float = 0.15,
        wavelength: float = 12.0,
        others: tuple[Solid, ...] = (),
    ) -> None:
        """Scans of the docks among `objects`, and of `others` (indexed after the docks)."""
        self.model = model
        self.objects = [o for o in objects if o.object_class.startswith("dock")]
        self.solids = [
            Solid(tuple(dock_parts(o)), np.array(o.position), np.radians(o.yaw_deg))
            for o in self.objects
        ] + list(others)
        self.wave_amplitude = wave_amplitude
        self.wavelength = wavelength
        elevations = np.radians(
            np.linspace(model.elevation_min_deg, model.elevation_max_deg, model.rings)
        )
        azimuths = np.linspace(-np.pi, np.pi, model.azimuth_steps, endpoint=False)
        e, a = np.meshgrid(elevations, azimuths, indexing="ij")
        self.directions = np.column_stack(
            [(np.cos(e) * np.cos(a)).ravel(), (np.cos(e) * np.sin(a)).ravel(), np.sin(e).ravel()]
        )

    def scan(
        self,
        sensor_rotation: np.ndarray,
        sensor_position: np.ndarray,
        noise_sigma: float,
        rng: np.random.Generator,
        phase: float = 0.0,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Points in the sensor frame and, per point, the index of the solid hit (the dock in
        `objects`; WATER: water)."""
        scene = o3d.t.geometry.RaycastingScene()
        ids = {}
        for index, solid in enumerate(self.solids):
            for center, size in solid.boxes:
                mesh = _box_mesh(center, size, solid.yaw, solid.position)
                ids[scene.add_triangles(mesh)] = index
        half = self.model.max_range
        water = scene.add_triangles(
            _water_mesh(sensor_position, half, self.wave_amplitude, self.wavelength, phase)
        )
        ids[water] = WATER
        world_directions = self.directions @ sensor_rotation.T
        origins = np.broadcast_to(sensor_position, world_directions.shape)
        rays = o3d.core.Tensor(np.hstack([origins, world_directions]).astype(np.float32))
        hits = scene.cast_rays(rays)
        distance = hits["t_hit"].numpy()
        geometry = hits["geometry_ids"].numpy()
        keep = np.isfinite(distance) & (distance < self.model.max_range)
        distance, geometry = distance[keep], geometry[keep]
        sensor_sigma = np.hypot(self.model.range_sigma, 0.0)
        distance = distance + rng.normal(0.0, sensor_sigma, distance.shape)
        points = self.directions[keep] * distance[:, None]
        if noise_sigma > 0:
            points = points + rng.normal(0.0, noise_sigma, points.shape)
        labels = (
            np.array([ids.get(int(g), WATER) for g in geometry])
            if len(geometry)
            else (np.zeros(0, dtype=int))
        )
        return points.astype(np.float64), labels
