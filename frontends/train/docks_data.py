"""Training and test data for the learned dock model, from simulated LiDAR scans.

Each scene (one seed) puts one to four things on the water around a sensor 0.8-2.5 m above it
(rolled and pitched a little, the attitude known), ray-casts a scan with open3d (an OS1-128, or
in 30% of scenes a VLP-16), adds waves and Gaussian noise (sigma 0 to 1.0 m) and runs the dock
detector's clustering on it. The things: T, U, L and straight docks of varied lengths, widths
and freeboards (0.4-2.2 m) at any orientation and at 8-115 m, and what is not a dock: moored
vessels (hull and cabin), breakwaters and sea walls, buoys, floating debris, and the stern of a
large ship (the thesis's false dock). Every cluster is stored (its points, faces and box) and
labelled by the thing most of its points hit, with that thing's class (`none` for what is not a
dock) and its full footprint; the descriptor is computed from the stored clusters when the
model is trained, so changing it needs no new scans.

Run: `python -m frontends.train.docks_data --out build/docks` writes train.npz and test.npz
(train seeds from 0, test seeds from 1,000,000: other geometries, orientations and noise)."""

from __future__ import annotations

import argparse
import logging
from dataclasses import dataclass
from multiprocessing import Pool
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from frontends.dock_model import NO_DOCK, cluster_frame
from frontends.docks import DockCluster, DockDetector, DockDetectorConfig, Segment, level_rotation
from frontends.sim.lidar import OS1_128, VLP16, WATER, HarborScanner, Solid, dock_boxes
from slam.config import DOCK_CLASSES

log = logging.getLogger(__name__)

OTHER_KINDS = ("vessel", "breakwater", "sea_wall", "buoy", "debris", "ship_stern")
NOISE_SIGMAS = (0.0, 0.05, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0)
TEST_SEED = 1_000_000
OS1_SHARE = 0.7  # of the scans from an Ouster OS1-128, the rest from a Velodyne VLP-16
MIN_SHARE = 0.6  # a cluster is a thing's if this share of its points hit it


@dataclass(frozen=True)
class Thing:
    """One object of a scene: its kind, its shape and its footprint (levelled sensor frame)."""

    kind: str
    solid: Solid
    length: float
    width: float

    @property
    def is_dock(self) -> bool:
        return self.kind in DOCK_CLASSES


def _dock(kind: str, rng: np.random.Generator) -> tuple[list, float, float]:
    arm = rng.uniform(1.5, 3.0)
    freeboard = rng.uniform(0.4, 2.2)
    if kind == "dock_straight":
        length, width = rng.uniform(8, 40), rng.uniform(2, 5)
    elif kind == "dock_u":
        length, width = rng.uniform(8, 30), rng.uniform(6, 20)
    elif kind == "dock_t":
        length, width = rng.uniform(8, 30), rng.uniform(5, 16)
    else:
        length, width = rng.uniform(8, 30), rng.uniform(4, 12)
    return dock_boxes(kind, length, width, freeboard + 0.5, min(arm, width / 3)), length, width


def _box(center: tuple, size: tuple) -> tuple[np.ndarray, np.ndarray]:
    return np.array(center, dtype=float), np.array(size, dtype=float)


def _other(kind: str, rng: np.random.Generator) -> tuple[list, float, float]:
    """A thing that is not a dock: boxes from 0.5 m under the water up to its top."""
    if kind == "vessel":
        length, beam, freeboard = rng.uniform(5, 30), rng.uniform(2, 8), rng.uniform(0.8, 2.5)
        cabin, rise = rng.uniform(0.25, 0.5) * length, rng.uniform(1.0, 3.0)
        where = rng.uniform(-0.25, 0.25) * length
        return (
            [
                _box((0, 0, freeboard / 2 - 0.25), (length, beam, freeboard + 0.5)),
                _box((where, 0, freeboard + rise / 2), (cabin, 0.7 * beam, rise)),
            ],
            length,
            beam,
        )
    if kind in ("breakwater", "sea_wall"):
        length = rng.uniform(40, 150)
        width = rng.uniform(4, 15) if kind == "breakwater" else rng.uniform(1, 3)
        top = rng.uniform(1.5, 5.0)
        return [_box((0, 0, top / 2 - 0.25), (length, width, top + 0.5))], length, width
    if kind == "buoy":
        side, top = rng.uniform(0.5, 2.0), rng.uniform(0.8, 3.0)
        return [_box((0, 0, top / 2 - 0.25), (side, side, top + 0.5))], side, side
    if kind == "debris":
        length, width, top = rng.uniform(1, 6), rng.uniform(0.5, 2.5), rng.uniform(0.2, 0.8)
        return [_box((0, 0, top / 2 - 0.25), (length, width, top + 0.5))], length, width
    # A large ship's stern: the hull, and a deckhouse aft of midships.
    length, beam, freeboard = rng.uniform(60, 150), rng.uniform(14, 30), rng.uniform(4, 10)
    house = rng.uniform(10, 25)
    return (
        [
            _box((0, 0, freeboard / 2 - 0.25), (length, beam, freeboard + 0.5)),
            _box((-length / 2 + house, 0, freeboard + 4), (house, 0.8 * beam, 8)),
        ],
        length,
        beam,
    )


def scene_things(rng: np.random.Generator) -> list[Thing]:
    """One to four things around the sensor (at the origin), none overlapping."""
    things: list[Thing] = []
    for _ in range(int(rng.integers(1, 5))):
        dock = rng.random() < 0.55
        kind = str(rng.choice(DOCK_CLASSES if dock else OTHER_KINDS))
        boxes, length, width = _dock(kind, rng) if dock else _other(kind, rng)
        radius = 0.5 * np.hypot(length, width)
        bearing = rng.uniform(-np.pi, np.pi)
        distance = max(rng.uniform(8, 115), radius + 4)
        center = distance * np.array([np.cos(bearing), np.sin(bearing), 0.0])
        # A stern is what the sensor sees of a ship lying away from it; the rest turn any way.
        yaw = bearing + rng.normal(0, 0.3) if kind == "ship_stern" else rng.uniform(-np.pi, np.pi)
        if kind == "ship_stern":
            center = center + 0.5 * length * np.array([np.cos(yaw), np.sin(yaw), 0.0])
        clear = all(
            np.linalg.norm(center[:2] - t.solid.position[:2])
            > radius + 0.5 * np.hypot(t.length, t.width) + 3
            for t in things
        )
        if clear:
            things.append(Thing(kind, Solid(tuple(boxes), center, float(yaw)), length, width))
    return things


@dataclass
class SceneData:
    """A scene's clusters with the rules' class, each one's label, the kind of thing it mostly
    is and that thing's footprint (x, y, yaw, length, width; NaN where no dock), and the
    scene's docks (for recall)."""

    clusters: list[DockCluster]
    rule_classes: list[str]
    labels: list[str]  # the class, or NO_DOCK
    kinds: list[str]  # the kind of thing hit ("water", "mixed")
    footprints: np.ndarray  # (K, 5)
    sigma: float


@dataclass(frozen=True)
class Scan:
    """One scene's scan: its things, the points (sensor frame) with the index of the thing each
    hit (WATER: water), the sensor's attitude and the noise added."""

    things: list[Thing]
    points: np.ndarray
    hit: np.ndarray
    roll: float
    pitch: float
    sigma: float

    @property
    def levelled(self) -> np.ndarray:
        return self.points @ level_rotation(self.roll, self.pitch).T

    def hits(self) -> np.ndarray:
        return np.bincount(self.hit[self.hit >= 0], minlength=len(self.things))


def scan_scene(seed: int) -> Scan:
    """The scene of `seed`, scanned (everything drawn from one generator seeded with it)."""
    rng = np.random.default_rng(seed)
    sigma = float(rng.choice(NOISE_SIGMAS))
    things = scene_things(rng)
    roll, pitch = rng.normal(0, np.radians(2.0), 2)
    height = rng.uniform(0.8, 2.5)
    lidar = OS1_128 if rng.random() < OS1_SHARE else VLP16
    scanner = HarborScanner(
        [], lidar, wave_amplitude=rng.uniform(0.0, 0.35), others=tuple(t.solid for t in things)
    )
    points, hit = scanner.scan(
        level_rotation(roll, pitch),
        np.array([0.0, 0.0, height]),
        sigma,
        rng,
        phase=rng.uniform(0, 2 * np.pi),
    )
    return Scan(things, points, hit, float(roll), float(pitch), sigma)


def simulate_scene(seed: int) -> SceneData:
    scan = scan_scene(seed)
    detector = DockDetector(DockDetectorConfig(noise_sigma=max(scan.sigma, 0.05), model=None))
    levelled = scan.levelled
    clusters = detector.clusters(levelled)
    tree = cKDTree(levelled)
    owners = [_owner(c, tree, scan.hit) for c in clusters]
    labels, kinds, footprints = [], [], np.full((len(clusters), 5), np.nan)
    for k, owner in enumerate(owners):
        thing = scan.things[owner] if owner >= 0 else None
        kinds.append(thing.kind if thing else ("water" if owner == WATER else "mixed"))
        labels.append(thing.kind if thing and thing.is_dock else NO_DOCK)
        if thing and thing.is_dock:
            footprints[k] = [*thing.solid.position[:2], thing.solid.yaw, thing.length, thing.width]
    rules = [detector.classify(c)[0] for c in clusters]
    return SceneData(clusters, rules, labels, kinds, footprints, scan.sigma)


MIXED = -2


def _owner(cluster: DockCluster, tree: cKDTree, hit: np.ndarray) -> int:
    """The thing most of a cluster's points hit (WATER; MIXED if none has `MIN_SHARE`)."""
    _, nearest = tree.query(cluster.cloud)
    values, counts = np.unique(hit[nearest], return_counts=True)
    if counts.max() < MIN_SHARE * counts.sum():
        return MIXED
    return int(values[np.argmax(counts)])


def footprint_target(cluster: DockCluster, footprint: np.ndarray) -> np.ndarray:
    """A footprint (x, y, yaw, length, width) in the cluster frame, as `FOOTPRINT` orders it."""
    origin, axes = cluster_frame(cluster)
    x, y, yaw, length, width = footprint
    offset = (np.array([x, y]) - origin) @ axes
    major = axes.T @ np.array([np.cos(yaw), np.sin(yaw)])
    angle = 2 * np.arctan2(major[1], major[0])
    return np.array([*offset, np.log(length), np.log(width), np.cos(angle), np.sin(angle)])


def build(first_seed: int, scenes: int, processes: int = 2) -> dict[str, np.ndarray]:
    """Simulate `scenes` seeds from `first_seed` and stack them (in seed order)."""
    seeds = range(first_seed, first_seed + scenes)
    with Pool(processes) as pool:
        data = pool.map(simulate_scene, seeds, chunksize=8)
    clusters = [c for d in data for c in d.clusters]
    return {
        **pack_clusters(clusters),
        "rule_classes": np.array([r for d in data for r in d.rule_classes], dtype="U16"),
        "labels": np.array([label for d in data for label in d.labels], dtype="U16"),
        "kinds": np.array([kind for d in data for kind in d.kinds], dtype="U16"),
        "footprints": np.concatenate([d.footprints for d in data]).reshape(-1, 5),
        "sigmas": np.concatenate([np.full(len(d.labels), d.sigma) for d in data]),
        "scene": np.concatenate(
            [np.full(len(d.labels), s) for s, d in zip(seeds, data, strict=True)]
        ),
    }


def pack_clusters(clusters: list[DockCluster]) -> dict[str, np.ndarray]:
    """Clusters as flat arrays (ragged parts with offsets), for an .npz."""
    segments = [[*f.center, *f.direction, f.length, f.points] for c in clusters for f in c.segments]
    return {
        "center": np.array([c.center for c in clusters]).reshape(-1, 3),
        "axes": np.array([c.axes for c in clusters]).reshape(-1, 2, 2),
        "extent": np.array([c.extent for c in clusters]).reshape(-1, 3),
        "occupancy": np.array([c.occupancy for c in clusters]),
        "bands": np.array([c.bands for c in clusters]).reshape(-1, 3),
        "ends": np.array([c.ends for c in clusters]).reshape(-1, 2),
        "points": np.array([c.points for c in clusters], dtype=int),
        "cloud": np.concatenate([c.cloud for c in clusters]).astype(np.float32).reshape(-1, 3),
        "heights": np.concatenate([c.heights for c in clusters]).astype(np.float32),
        "cloud_sizes": np.array([len(c.cloud) for c in clusters], dtype=int),
        "segments": np.array(segments, dtype=float).reshape(-1, 6),
        "segment_counts": np.array([len(c.segments) for c in clusters], dtype=int),
    }


def unpack_clusters(data) -> list[DockCluster]:
    cloud_ends = np.cumsum(data["cloud_sizes"])
    segment_ends = np.cumsum(data["segment_counts"])
    clusters = []
    for k in range(len(data["points"])):
        cloud = slice(cloud_ends[k] - data["cloud_sizes"][k], cloud_ends[k])
        rows = data["segments"][segment_ends[k] - data["segment_counts"][k] : segment_ends[k]]
        segments = tuple(Segment(r[:2], r[2:4], float(r[4]), int(r[5])) for r in rows)
        clusters.append(
            DockCluster(
                data["center"][k],
                data["axes"][k],
                data["extent"][k],
                float(data["occupancy"][k]),
                data["bands"][k],
                data["ends"][k],
                int(data["points"][k]),
                segments,
                data["cloud"][cloud].astype(float),
                data["heights"][cloud].astype(float),
            )
        )
    return clusters


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("build/docks"))
    parser.add_argument("--train-scenes", type=int, default=5500)
    parser.add_argument("--test-scenes", type=int, default=1500)
    parser.add_argument("--processes", type=int, default=2)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args.out.mkdir(parents=True, exist_ok=True)
    for name, first, count in (
        ("train", 0, args.train_scenes),
        ("test", TEST_SEED, args.test_scenes),
    ):
        data = build(first, count, args.processes)
        np.savez_compressed(args.out / f"{name}.npz", **data)
        log.info("%s: %d scenes, %d clusters -> %s", name, count, len(data["labels"]), args.out)


if __name__ == "__main__":
    main()
