"""LiDAR dock detector (thesis 3.2.2, after Pereira), with open3d: level the cloud with the IMU
attitude, remove the water surface (RANSAC plane), voxel-downsample, cluster (DBSCAN), merge the
pieces of one dock that occlusion split apart, describe each cluster (oriented box, extent,
footprint occupancy, the straight runs of its visible faces) and classify it as a T, U or
straight dock with a geometric classifier. No I/O: points in, standardized features out.

A LiDAR level with the deck sees a dock's vertical faces, often only those turned to it, so the
classifier reads the arrangement of face segments (where two faces meet, and how far apart
parallel faces are) rather than the filled footprint, which it rarely sees."""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import numpy as np
import open3d as o3d
from pydantic import Field
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from frontends.dock_model import NO_DOCK, OnnxDockModel
from slam.config import StrictModel
from slam.measurements import Feature


class DockDetectorConfig(StrictModel):
    water_distance: float = Field(0.35, gt=0)  # m: RANSAC inlier band around the water plane
    # The cloud comes levelled by the attitude, so the water plane is searched for only within
    # this tilt (the attitude error it may leave, plus the swell's slope).
    water_max_tilt_deg: float = Field(5.0, gt=0, lt=90)
    min_height_above_water: float = Field(0.3, ge=0)  # m
    # Points kept above the water plane by this many noise sigmas more, but never by more than
    # a dock's freeboard: at high noise a wider clearance would cut the docks away, and the
    # wave noise that a narrower one lets through is left to the clustering.
    water_clearance: float = Field(3.5, ge=0)
    dock_freeboard: float = Field(1.0, gt=0)  # m
    voxel: float = Field(0.25, gt=0)  # m
    cluster_eps: float = Field(3.0, gt=0)  # m, DBSCAN neighbourhood (a dock's faces may gap)
    cluster_min_points: int = Field(6, ge=1)
    min_extent: float = Field(2.5, gt=0)  # m: smaller clusters are buoys or boats, not docks
    max_extent: float = Field(80.0, gt=0)
    max_range: float = Field(120.0, gt=0)
    min_range: float = Field(1.0, ge=0)  # m: no-return beams come as zeros; the hull is near
    straight_aspect: float = Field(2.5, gt=1)  # length / width of a straight pier
    grid: int = Field(5, ge=3)  # footprint occupancy grid, cells per side of the box
    noise_sigma: float = Field(0.05, ge=0)  # m, LiDAR point noise assumed in the covariance
    # A cluster may be only the faces turned to the sensor: its box centre can be off by about
    # half the unseen depth of the dock.
    unseen_depth_sigma: float = Field(0.8, ge=0)  # m
    # Clusters whose points come this close are pieces of one dock; so are clusters with faces
    # that would meet within `junction_reach` of their visible ends (an occluded junction).
    merge_gap: float = Field(2.0, ge=0)  # m
    junction_reach: float = Field(6.0, ge=0)  # m
    # Face segments: RANSAC line inlier band, the shortest run kept, the gap that splits a run.
    segment_inlier: float = Field(0.3, gt=0)  # m
    segment_min_length: float = Field(1.5, gt=0)  # m
    segment_gap: float = Field(1.5, gt=0)  # m
    # Parallel faces at least this far apart are the two arms of a U (a pier's own two sides
    # are its width apart).
    u_arm_separation: float = Field(4.5, gt=0)  # m
    # Two faces meeting end to end, both at least this long: the corner of a U's base.
    u_corner_length: float = Field(4.0, gt=0)  # m
    # A learned dock model (ONNX, frontends.dock_model): class (or no dock) and the full
    # footprint of each cluster, in place of the geometric rules and the visible box's centre.
    # asv-slam ships one trained on simulated scans (`SHIPPED_MODEL`, frontends/models/docks.md;
    # `--learned`); not the default yet: benchmarks/results/frontends.md has where it is better
    # (what is no dock, far and noisy docks) and where not (a lone face seen broadside).
    model: str | None = None


@dataclass(frozen=True)
class Segment:
    """A straight run of visible face, top view of the levelled sensor frame."""

    center: np.ndarray  # (2,) m
    direction: np.ndarray  # (2,) unit
    length: float  # m
    points: int

    def position_along(self, point: np.ndarray) -> float:
        """Where `point` projects on the segment: 0 at one end, 1 at the other."""
        return float((point - self.center) @ self.direction / self.length + 0.5)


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
    segments: tuple[Segment, ...] = ()  # the visible faces, longest first
    cloud: np.ndarray | None = None  # (N, 3) its points, levelled sensor frame
    heights: np.ndarray | None = None  # (N,) m above the water plane (above its lowest if none)


def level_rotation(roll: float, pitch: float) -> np.ndarray:
    """Rotation taking sensor axes to a frame with z up and the sensor's heading kept."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return ry @ rx


class DockDetector:
    def __init__(self, config: DockDetectorConfig | None = None) -> None:
        self.config = config or DockDetectorConfig()
        self.model = None if self.config.model is None else OnnxDockModel(self.config.model)

    def detect(self, points: np.ndarray, roll: float = 0.0, pitch: float = 0.0) -> list[Feature]:
        """Docks in a scan. `points` (N, 3) in the sensor frame; roll/pitch of the sensor (rad)."""
        level = level_rotation(roll, pitch)
        features = []
        for cluster in self.clusters(points @ level.T):
            feature = self._feature(cluster) if self.model else self._rule_feature(cluster)
            if feature is not None:
                features.append(_unlevel(feature, level))
        return features

    def _rule_feature(self, cluster: DockCluster) -> Feature:
        object_class, confidence = self.classify(cluster)
        return Feature(
            object_class,
            cluster.center,
            self._covariance(cluster),
            confidence,
            extent=cluster.extent,
        )

    def _feature(self, cluster: DockCluster) -> Feature | None:
        """The model's dock at its footprint's centre (levelled frame), or None if no dock."""
        rule_class, _ = self.classify(cluster)
        dock = self.model.estimate(cluster, rule_class, self.config.noise_sigma)
        if dock.object_class == NO_DOCK:
            return None
        covariance = np.eye(3) * 0.3**2
        covariance[:2, :2] = dock.covariance + np.eye(2) * self.config.noise_sigma**2
        return Feature(
            dock.object_class,
            np.append(dock.center, cluster.center[2]),
            covariance,
            dock.confidence,
            orientation_xyzw=Rotation.from_euler("z", dock.yaw).as_quat(),
            extent=np.array([dock.length, dock.width, cluster.extent[2]]),
        )

    def clusters(self, levelled: np.ndarray) -> list[DockCluster]:
        config = self.config
        distance = np.linalg.norm(levelled[:, :2], axis=1)
        near = (distance < config.max_range) & (distance > config.min_range)
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(levelled[near]))
        if len(cloud.points) < 3:
            return []
        above, plane = self._remove_water(cloud)
        if len(above.points) < config.cluster_min_points:
            return []
        sparse = above.voxel_down_sample(config.voxel)
        labels = np.asarray(sparse.cluster_dbscan(config.cluster_eps, config.cluster_min_points))
        xyz = np.asarray(sparse.points)
        pieces = [xyz[labels == label] for label in range(labels.max() + 1)]
        described = [self._describe(points, faces, plane) for points, faces in self._merge(pieces)]
        return [c for c in described if c is not None]

    def _merge(self, pieces: list[np.ndarray]) -> list[tuple[np.ndarray, list[Segment]]]:
        """Join the pieces of one dock, as long as the union is no larger than a dock can be:
        pieces whose points come within `merge_gap`, or whose faces meet (one face, extended
        by at most `junction_reach`, runs into the other: the stem of a T whose end near the
        bar is hidden). Returns each dock's points with its face segments."""
        pieces = [p for p in pieces if len(p)]
        faces = [self.face_segments(p[:, :2]) for p in pieces]
        merged = True
        while merged and len(pieces) > 1:
            merged = False
            for i, j in itertools.combinations(range(len(pieces)), 2):
                union = np.vstack([pieces[i], pieces[j]])
                if np.ptp(union[:, :2], axis=0).max() > self.config.max_extent:
                    continue
                if self._touch(pieces[i], pieces[j]) or self._faces_meet(faces[i], faces[j]):
                    keep = [k for k in range(len(pieces)) if k not in (i, j)]
                    pieces = [pieces[k] for k in keep] + [union]
                    faces = [faces[k] for k in keep] + [self.face_segments(union[:, :2])]
                    merged = True
                    break
        return list(zip(pieces, faces, strict=True))

    def _touch(self, a: np.ndarray, b: np.ndarray) -> bool:
        gap, _ = cKDTree(b[:, :2]).query(a[:, :2], distance_upper_bound=self.config.merge_gap)
        return bool(np.isfinite(gap).any())

    def _faces_meet(self, faces_a: list[Segment], faces_b: list[Segment]) -> bool:
        reach = self.config.junction_reach
        for a, b in itertools.product(faces_a, faces_b):
            if abs(float(a.direction @ b.direction)) >= 0.4:
                continue
            where = _junction(a, b)
            if where is not None and _reaches(a, where, reach) and _reaches(b, where, reach):
                return True
        return False

    def _remove_water(
        self, cloud: o3d.geometry.PointCloud
    ) -> tuple[o3d.geometry.PointCloud, tuple[np.ndarray, float] | None]:
        """The points above the water, and the water plane (None where none is in view)."""
        # The water band widens with the point noise: noisy water must not pass as a dock.
        noise = self.config.noise_sigma
        band = self.config.water_distance + 2.0 * noise
        xyz = np.asarray(cloud.points)
        plane = water_plane(xyz, band, np.radians(self.config.water_max_tilt_deg))
        if plane is None:  # no water in view: keep everything
            return cloud, None
        normal, offset = plane
        clearance = min(self.config.water_clearance * noise, self.config.dock_freeboard)
        keep = xyz @ normal + offset > self.config.min_height_above_water + clearance
        return cloud.select_by_index(np.flatnonzero(keep)), plane

    def _describe(
        self, xyz: np.ndarray, faces: list[Segment], plane: tuple[np.ndarray, float] | None
    ) -> DockCluster | None:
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
        segments = tuple(faces)
        heights = xyz[:, 2] - xyz[:, 2].min() if plane is None else xyz @ plane[0] + plane[1]
        return DockCluster(
            center,
            axes,
            extent,
            float(grid.mean()),
            bands,
            ends,
            len(xyz),
            segments,
            xyz,
            heights,
        )

    def face_segments(self, xy: np.ndarray, max_segments: int = 5) -> list[Segment]:
        """Straight runs of face by sequential RANSAC lines (seeded: the same scan gives the
        same answer), longest first."""
        config = self.config
        rng = np.random.default_rng(0)
        remaining, segments = xy, []
        for _ in range(max_segments):
            if len(remaining) < config.cluster_min_points:
                break
            inliers = _ransac_line(remaining, rng, config.segment_inlier)
            runs = _runs(remaining[inliers], config.segment_gap)
            segments += [
                run
                for run in runs
                if run.length >= config.segment_min_length
                and run.points >= config.cluster_min_points
            ]
            remaining = remaining[~inliers]
        return sorted(segments, key=lambda segment: -segment.length)

    def classify(self, cluster: DockCluster) -> tuple[str, float]:
        """The geometric rules, from the visible faces: T where one face meets another near its
        middle (the stem on the bar); U where two parallel faces stand an arm's separation
        apart, or two long faces meet end to end (a corner of the base); straight where the
        faces are one long run with at most a short end face. Otherwise the footprint bands
        decide (see `_classify_bands`). The learned model reads their answer as one input."""
        faces = cluster.segments
        config = self.config
        for a, b in itertools.combinations(faces, 2):
            cosine = abs(float(a.direction @ b.direction))
            if cosine < 0.4:  # about perpendicular
                where = _junction(a, b)
                if where is None:
                    continue
                ta, tb = a.position_along(where), b.position_along(where)
                reach = config.junction_reach
                a_end, b_end = _reaches_end(a, where, reach), _reaches_end(b, where, reach)
                if min(a.length, b.length) >= 2.0 and (
                    (_near_middle(ta) and b_end) or (_near_middle(tb) and a_end)
                ):
                    return "dock_t", 0.8
                if min(a.length, b.length) >= config.u_corner_length and (
                    _reaches_end(a, where, 1.0) and _reaches_end(b, where, 1.0)
                ):
                    return "dock_u", 0.7
            elif cosine > 0.94 and min(a.length, b.length) >= 3.0:  # about parallel
                normal = np.array([-a.direction[1], a.direction[0]])
                if abs(float((b.center - a.center) @ normal)) >= config.u_arm_separation:
                    return "dock_u", 0.75
        if faces and faces[0].length >= 2.5 * max(
            [config.segment_min_length]
            + [f.length for f in faces[1:] if abs(float(f.direction @ faces[0].direction)) < 0.4]
        ):
            return "dock_straight", 0.8
        return self._classify_bands(cluster)

    def _classify_bands(self, cluster: DockCluster) -> tuple[str, float]:
        """Footprint occupancy, for a dock seen whole: straight is a long solid bar, U has both
        side bands full and the middle open, T the middle band full and the sides only at one
        end."""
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


def _unlevel(feature: Feature, level: np.ndarray) -> Feature:
    """A feature found in the levelled frame, in the sensor frame."""
    orientation = feature.orientation_xyzw
    if orientation is not None:
        orientation = (Rotation.from_matrix(level.T) * Rotation.from_quat(orientation)).as_quat()
    return replace(
        feature,
        position=level.T @ feature.position,
        covariance=level.T @ feature.covariance @ level,
        orientation_xyzw=orientation,
    )


def water_plane(
    xyz: np.ndarray, band: float, max_tilt: float, tries: int = 400, sample: int = 8192
) -> tuple[np.ndarray, float] | None:
    """Upward unit normal and offset of the plane, tilted at most `max_tilt` (rad), that most
    points lie within `band` of (seeded RANSAC on a subsample), or None if there is none.

    Not open3d's segment_plane: its OpenMP threads draw from one generator in whatever order
    they run, so the same scan gave a different plane from run to run (one run in six left far
    water above a tilted plane, to be clustered as docks). Weighting inliers by squared range
    (the water area a return stands for) was tried: recall fell from 97 to 92% at 0.2 m noise."""
    if len(xyz) < 3:
        return None
    rng = np.random.default_rng(0)
    pick = xyz[rng.choice(len(xyz), min(sample, len(xyz)), replace=False)]
    triples = pick[rng.integers(0, len(pick), (tries, 3))]
    normals = np.cross(triples[:, 1] - triples[:, 0], triples[:, 2] - triples[:, 0])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    valid = length[:, 0] > 1e-9
    normals = normals[valid] / length[valid] * np.sign(normals[valid, 2:3])
    upright = normals[:, 2] >= np.cos(max_tilt)
    if not upright.any():
        return None
    normals = normals[upright]
    offsets = -np.einsum("ij,ij->i", normals, triples[valid][upright, 0])
    # MSAC: truncated squared residuals, not the inlier count, which a plane tilted by the
    # waves under its three points ties with the true one.
    cost = np.minimum((pick @ normals.T + offsets) ** 2, band**2).sum(axis=0)
    best = int(np.argmin(cost))
    return _refit_plane(pick, normals[best], float(offsets[best]), band, max_tilt)


def _refit_plane(
    xyz: np.ndarray, normal: np.ndarray, offset: float, band: float, max_tilt: float
) -> tuple[np.ndarray, float]:
    """Local optimisation (LO-RANSAC): the least-squares plane of the inliers, kept while it
    lowers the MSAC cost. The best of a few hundred sampled triples is still tilted by the waves
    under it, by enough to leave water 100 m off above it."""

    def cost(normal: np.ndarray, offset: float) -> float:
        return float(np.minimum((xyz @ normal + offset) ** 2, band**2).sum())

    best = cost(normal, offset)
    for _ in range(3):
        inliers = xyz[np.abs(xyz @ normal + offset) < band]
        centre = inliers.mean(axis=0)
        _, _, vt = np.linalg.svd(inliers - centre, full_matrices=False)
        candidate = vt[-1] * np.sign(vt[-1][2])
        candidate_offset = -float(candidate @ centre)
        candidate_cost = cost(candidate, candidate_offset)
        if candidate[2] < np.cos(max_tilt) or candidate_cost >= best:
            break
        normal, offset, best = candidate, candidate_offset, candidate_cost
    return normal, offset


def _ransac_line(xy: np.ndarray, rng: np.random.Generator, band: float, tries: int = 60):
    """Inlier mask of the line through two points that most points lie within `band` of."""
    best = np.zeros(len(xy), dtype=bool)
    for _ in range(tries):
        i, j = rng.choice(len(xy), 2, replace=False)
        direction = xy[j] - xy[i]
        norm = np.linalg.norm(direction)
        if norm < 1e-6:
            continue
        normal = np.array([-direction[1], direction[0]]) / norm
        inliers = np.abs((xy - xy[i]) @ normal) < band
        if inliers.sum() > best.sum():
            best = inliers
    return best


def _runs(points: np.ndarray, gap: float) -> list[Segment]:
    """The inliers of one line split where consecutive points along it are `gap` apart."""
    if len(points) < 2:
        return []
    mean = points.mean(axis=0)
    _, vectors = np.linalg.eigh(np.cov((points - mean).T))
    direction = vectors[:, -1]
    along = (points - mean) @ direction
    order = np.argsort(along)
    breaks = np.flatnonzero(np.diff(along[order]) > gap) + 1
    runs = []
    for run in np.split(order, breaks):
        low, high = along[run].min(), along[run].max()
        center = mean + direction * (low + high) / 2
        offset = float(np.mean((points[run] - center) @ np.array([-direction[1], direction[0]])))
        center = center + offset * np.array([-direction[1], direction[0]])
        runs.append(Segment(center, direction, float(max(high - low, 1e-6)), len(run)))
    return runs


def _junction(a: Segment, b: Segment) -> np.ndarray | None:
    """Where the lines of two segments cross."""
    matrix = np.column_stack([a.direction, -b.direction])
    if abs(np.linalg.det(matrix)) < 1e-6:
        return None
    s, _ = np.linalg.solve(matrix, b.center - a.center)
    return a.center + s * a.direction


def _reaches(segment: Segment, point: np.ndarray, reach: float) -> bool:
    """Whether `point` lies on the segment or beyond one of its ends by at most `reach` m."""
    t = segment.position_along(point)
    return -reach / segment.length <= t <= 1 + reach / segment.length


def _reaches_end(segment: Segment, point: np.ndarray, reach: float) -> bool:
    """Whether `point` is near an end of the segment (its last fifth, or beyond by <= reach)."""
    t = segment.position_along(point)
    return _reaches(segment, point, reach) and (t <= 0.2 or t >= 0.8)


def _near_middle(t: float) -> bool:
    return 0.3 <= t <= 0.7
