"""LiDAR dock detector (thesis 3.2.2, after Pereira), with open3d: level the cloud with the IMU
attitude, remove the water surface (RANSAC plane), voxel-downsample, cluster (DBSCAN), describe
each cluster (oriented box, extent, footprint occupancy) and classify it as a T, U or straight dock
with a geometric classifier. No I/O: points in, standardized features out."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from pydantic import Field

from slam.config import StrictModel
from slam.measurements import Feature


class DockDetectorConfig(StrictModel):
    water_distance: float = Field(0.35, gt=0)  # m: RANSAC inlier band around the water plane
    min_height_above_water: float = Field(0.3, ge=0)  # m
    voxel: float = Field(0.25, gt=0)  # m
    cluster_eps: float = Field(3.0, gt=0)  # m, DBSCAN neighbourhood (a dock's faces may gap)
    cluster_min_points: int = Field(6, ge=1)
    min_extent: float = Field(2.5, gt=0)  # m: smaller clusters are buoys or boats, not docks
    max_extent: float = Field(80.0, gt=0)
    max_range: float = Field(80.0, gt=0)
    min_range: float = Field(1.0, ge=0)  # m: no-return beams come as zeros; the hull is near
    straight_aspect: float = Field(2.5, gt=1)  # length / width of a straight pier
    grid: int = Field(5, ge=3)  # footprint occupancy grid, cells per side of the box
    noise_sigma: float = Field(0.05, ge=0)  # m, LiDAR point noise assumed in the covariance
    # A cluster may be only the faces turned to the sensor: its box centre can be off by about
    # half the unseen depth of the dock.
    unseen_depth_sigma: float = Field(0.8, ge=0)  # m


@dataclass(frozen=True)
class DockCluster:
    """One cluster's description, in the levelled sensor frame."""

    center: np.ndarray  # footprint box centre (x, y) and mean height (z)
    axes: np.ndarray  # 2x2, columns: major and minor footprint axes
    extent: np.ndarray  # length (major), width (minor), height
    occupancy: float  # occupied share of the footprint box
    bands: np.ndarray  # occupancy of the left, middle and right thirds (along the minor axis)
    ends: np.ndarray  # occupancy of the first and last third along the major axis
    points: int


def level_rotation(roll: float, pitch: float) -> np.ndarray:
    """Rotation taking sensor axes to a frame with z up and the sensor's heading kept."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return ry @ rx


class DockDetector:
    def __init__(self, config: DockDetectorConfig | None = None) -> None:
        self.config = config or DockDetectorConfig()

    def detect(self, points: np.ndarray, roll: float = 0.0, pitch: float = 0.0) -> list[Feature]:
        """Docks in a scan. `points` (N, 3) in the sensor frame; roll/pitch of the sensor (rad)."""
        level = level_rotation(roll, pitch)
        clusters = self.clusters(points @ level.T)
        features = []
        for cluster in clusters:
            object_class, confidence = self.classify(cluster)
            position = level.T @ cluster.center
            covariance = level.T @ self._covariance(cluster) @ level
            features.append(
                Feature(object_class, position, covariance, confidence, extent=cluster.extent)
            )
        return features

    def clusters(self, levelled: np.ndarray) -> list[DockCluster]:
        config = self.config
        distance = np.linalg.norm(levelled[:, :2], axis=1)
        near = (distance < config.max_range) & (distance > config.min_range)
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(levelled[near]))
        if len(cloud.points) < 3:
            return []
        above = self._remove_water(cloud)
        if len(above.points) < config.cluster_min_points:
            return []
        sparse = above.voxel_down_sample(config.voxel)
        labels = np.asarray(sparse.cluster_dbscan(config.cluster_eps, config.cluster_min_points))
        xyz = np.asarray(sparse.points)
        described = [self._describe(xyz[labels == label]) for label in range(labels.max() + 1)]
        return [c for c in described if c is not None]

    def _remove_water(self, cloud: o3d.geometry.PointCloud) -> o3d.geometry.PointCloud:
        # The water band widens with the point noise: noisy water must not pass as a dock.
        noise = self.config.noise_sigma
        band = self.config.water_distance + 2.0 * noise
        plane, _ = cloud.segment_plane(band, 3, 200)
        a, b, c, d = plane
        if abs(c) < 0.9:  # not horizontal: no water in view, keep everything
            return cloud
        normal = np.array([a, b, c]) * np.sign(c)
        offset = d * np.sign(c)
        xyz = np.asarray(cloud.points)
        height = xyz @ normal + offset
        keep = height > self.config.min_height_above_water + 3.5 * noise
        return cloud.select_by_index(np.flatnonzero(keep))

    def _describe(self, xyz: np.ndarray) -> DockCluster | None:
        config = self.config
        if len(xyz) < config.cluster_min_points:
            return None
        xy = xyz[:, :2]
        mean = xy.mean(axis=0)
        _, vectors = np.linalg.eigh(np.cov((xy - mean).T))
        axes = vectors[:, ::-1]  # major first
        local = (xy - mean) @ axes
        low, high = local.min(axis=0), local.max(axis=0)
        size = high - low
        if size[0] < config.min_extent or size[0] > config.max_extent:
            return None
        center_local = (low + high) / 2
        center = np.append(mean + axes @ center_local, xyz[:, 2].mean())
        # A coarse grid scaled to the box: a LiDAR mostly sees a dock's vertical faces, so its
        # outline, not its deck, is what fills the cells.
        cells = np.array([config.grid, config.grid if size[1] > config.min_extent else 1])
        scaled = (local - low) / np.maximum(size, 1e-6) * cells
        index = np.minimum(scaled.astype(int), cells - 1)
        grid = np.zeros(cells, dtype=bool)
        grid[index[:, 0], index[:, 1]] = True
        last = cells[1] - 1
        bands = np.array([grid[:, 0].mean(), grid[:, last // 2].mean(), grid[:, last].mean()])
        ends = np.array([grid[0].mean(), grid[-1].mean()])
        extent = np.array([size[0], max(size[1], config.voxel), np.ptp(xyz[:, 2])])
        return DockCluster(center, axes, extent, float(grid.mean()), bands, ends, len(xyz))

    def classify(self, cluster: DockCluster) -> tuple[str, float]:
        """Straight: a long, solid bar. U: both side bands full, the middle open. T: the middle
        band full, the sides only at one end. Anything else: unknown."""
        length, width = cluster.extent[:2]
        left, middle, right = cluster.bands
        if length / width >= self.config.straight_aspect and cluster.occupancy > 0.5:
            return "dock_straight", min(0.95, 0.5 + cluster.occupancy / 2)
        if width < self.config.min_extent:
            return "unknown", 0.3
        sides = min(left, right)
        if sides > 0.6 and middle < sides - 0.2:
            return "dock_u", float(np.clip(0.5 + sides - middle, 0.3, 0.95))
        if middle > 0.6 and max(left, right) < middle - 0.2:
            return "dock_t", float(np.clip(0.5 + middle - max(left, right), 0.3, 0.95))
        return "unknown", 0.3

    def _covariance(self, cluster: DockCluster) -> np.ndarray:
        """Centroid uncertainty: a partly seen dock's box centre is off by a share of its size;
        range noise adds to it."""
        spread = (
            (0.12 * cluster.extent[:2]) ** 2
            + self.config.noise_sigma**2
            + np.array([0.0, self.config.unseen_depth_sigma**2])
        )
        range_term = (0.002 * np.linalg.norm(cluster.center[:2])) ** 2
        horizontal = cluster.axes @ np.diag(spread + range_term) @ cluster.axes.T
        covariance = np.eye(3) * 0.3**2
        covariance[:2, :2] = horizontal + np.eye(2) * 1e-4
        return covariance
