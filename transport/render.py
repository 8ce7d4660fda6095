"""Pictures of a map snapshot (PNG and SVG) with matplotlib, ground truth overlaid when known."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Ellipse

ODOMETRY_GREEN = "#2ca02c"
EDGE_YELLOW = "#e6c200"


def covariance_ellipse(
    center: np.ndarray, covariance: np.ndarray, sigmas: float = 3.0, **style
) -> Ellipse:
    """The `sigmas`-sigma ellipse of a 2x2 covariance, by eigen-decomposition (thesis 3.3.3)."""
    values, vectors = np.linalg.eigh(covariance)
    angle = np.degrees(np.arctan2(vectors[1, 1], vectors[0, 1]))
    width, height = 2 * sigmas * np.sqrt(np.clip(values[::-1], 0, None))
    return Ellipse(center, width, height, angle=angle, **style)


def render_map(
    snapshot: dict, out: Path, truth_xy: np.ndarray | None = None, title: str = "asv-slam map"
) -> list[Path]:
    """Draw the trajectory (odometry nodes as green arrows, yellow edges), the latest pose's 3-sigma
    ellipse and the ground truth; write `out` as .png and .svg."""
    figure, axes = plt.subplots(figsize=(9, 8))
    trajectory = np.array(snapshot.get("trajectory") or [])
    if truth_xy is not None:
        axes.plot(truth_xy[:, 0], truth_xy[:, 1], color="0.6", lw=1, ls="--", label="ground truth")
    if len(trajectory):
        x, y = trajectory[:, 1], trajectory[:, 2]
        axes.plot(x, y, color=EDGE_YELLOW, lw=1.2, label="odometry-odometry edges")
        step = max(1, len(trajectory) // 60)
        qx, qy, qz, qw = trajectory[::step, 4:8].T
        yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy**2 + qz**2))
        axes.quiver(
            x[::step],
            y[::step],
            np.cos(yaw),
            np.sin(yaw),
            color=ODOMETRY_GREEN,
            scale=40,
            width=0.004,
            label="odometry nodes",
        )
    pose = snapshot.get("pose")
    if pose:
        center = np.array(pose["position"][:2])
        covariance = np.array(pose["covariance"])[:2, :2]
        axes.add_patch(
            covariance_ellipse(
                center, covariance, fill=False, ec="k", lw=1.0, label="3-sigma, latest pose"
            )
        )
        sigma = np.sqrt(np.diag(covariance))
        axes.annotate(
            f"kf {pose['keyframe']}\nσ {sigma[0]:.2f}/{sigma[1]:.2f} m",
            center,
            textcoords="offset points",
            xytext=(8, 8),
            fontsize=8,
        )
    axes.set_aspect("equal", adjustable="datalim")
    axes.set_xlabel("east (m)")
    axes.set_ylabel("north (m)")
    axes.set_title(title)
    axes.grid(True, lw=0.3)
    axes.legend(loc="best", fontsize=8)
    written = []
    for suffix in (".png", ".svg"):
        path = Path(out).with_suffix(suffix)
        figure.savefig(path, dpi=120, bbox_inches="tight")
        written.append(path)
    plt.close(figure)
    return written
