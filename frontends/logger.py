"""Data logger (thesis 3.3.3): when a feature is published, the raw data behind it is kept in a
per-observation folder (image PNG, cloud PCD, navigation as text), within a disk budget."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d

from transport.wire import strict_json


class DataLogger:
    """`root/<detector>/<stamp>/`: image.png, cloud.pcd, navigation.txt, features.json.

    After each observation the oldest folders are deleted until the tree fits `budget_bytes`.
    """

    def __init__(self, root: Path, budget_bytes: int) -> None:
        self.root = Path(root)
        self.budget = budget_bytes
        self.root.mkdir(parents=True, exist_ok=True)

    def log(
        self,
        detector: str,
        stamp: float,
        features: list[dict],
        image: np.ndarray | None = None,
        cloud: np.ndarray | None = None,
        navigation: dict | None = None,
    ) -> Path:
        folder = self.root / detector / f"{stamp:.6f}"
        folder.mkdir(parents=True, exist_ok=True)
        if image is not None:
            cv2.imwrite(str(folder / "image.png"), image)
        if cloud is not None:
            points = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(cloud)))
            o3d.io.write_point_cloud(str(folder / "cloud.pcd"), points)
        if navigation is not None:
            lines = [
                f"{key} {strict_json.dumps(value)}" for key, value in sorted(navigation.items())
            ]
            (folder / "navigation.txt").write_text("\n".join(lines) + "\n")
        (folder / "features.json").write_text(strict_json.dumps(features, indent=1, default=float))
        self._rotate()
        return folder

    def _observations(self) -> list[Path]:
        folders = [
            p
            for detector in self.root.iterdir()
            if detector.is_dir()
            for p in detector.iterdir()
            if p.is_dir()
        ]
        return sorted(folders, key=lambda p: float(p.name))

    def size(self) -> int:
        return sum(f.stat().st_size for f in self.root.rglob("*") if f.is_file())

    def _rotate(self) -> None:
        folders = self._observations()
        total = self.size()
        while total > self.budget and len(folders) > 1:
            oldest = folders.pop(0)
            total -= sum(f.stat().st_size for f in oldest.rglob("*") if f.is_file())
            shutil.rmtree(oldest)
