"""Point-cloud input for the LiDAR front-ends: PCD files named by their capture time."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import open3d as o3d

from slam.errors import SlamError


def write_pcd(folder: Path, stamp: float, points: np.ndarray) -> Path:
    """`<folder>/<stamp>.pcd`, the stamp in s since epoch with microseconds."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{stamp:.6f}.pcd"
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=float)))
    o3d.io.write_point_cloud(str(path), cloud)
    return path


def read_pcd_folder(folder: Path) -> Iterator[tuple[float, np.ndarray]]:
    """(capture stamp, points) for every `<stamp>.pcd` in the folder, oldest first."""
    paths = sorted(Path(folder).glob("*.pcd"), key=lambda p: float(p.stem))
    if not paths:
        raise SlamError(f"no <stamp>.pcd files in {folder}")
    for path in paths:
        yield float(path.stem), np.asarray(o3d.io.read_point_cloud(str(path)).points)
