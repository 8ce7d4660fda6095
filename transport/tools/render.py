"""Pictures of a map snapshot (PNG and SVG) with matplotlib, ground truth overlaid when known."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Ellipse

from transport.view.legend import GREEN, ORANGE, PURPLE, RED, TURQUOISE, YELLOW

# The thesis's legend (3.3.3), opaque here: matplotlib's alpha says how much each shows.
ODOMETRY_GREEN, STATIC_TURQUOISE, MOVING_PURPLE, EDGE_YELLOW, EDGE_ORANGE, EDGE_RED = (
    color[:3] for color in (GREEN, TURQUOISE, PURPLE, YELLOW, ORANGE, RED)
)


def covariance_ellipse(
    center: np.ndarray, covariance: np.ndarray, sigmas: float = 3.0, **style
) -> Ellipse:
    """The `sigmas`-sigma ellipse of a 2x2 covariance, by eigen-decomposition (thesis 3.3.3)."""
    values, vectors = np.linalg.eigh(covariance)
    angle = np.degrees(np.arctan2(vectors[1, 1], vectors[0, 1]))
    width, height = 2 * sigmas * np.sqrt(np.clip(values[::-1], 0, None))
    return Ellipse(center, width, height, angle=angle, **style)


def render_map(
    snapshot: dict,
    out: Path,
    truth_xy: np.ndarray | None = None,
    title: str = "asv-slam map",
    truth_objects: list[dict] | None = None,
) -> list[Path]:
    """Draw the map with the thesis's legend (3.3.3): odometry nodes as green arrows joined by
    yellow edges, landmarks as turquoise (static) or purple (moving) spheres with 3-sigma
    ellipses and orange/red edges to the keyframes that saw them, node annotations, and the
    ground truth when known. Writes `out` as .png and .svg."""
    figure, axes = plt.subplots(figsize=(9, 8))
    trajectory = np.array(snapshot.get("trajectory") or [])
    if truth_xy is not None:
        axes.plot(truth_xy[:, 0], truth_xy[:, 1], color="0.6", lw=1, ls="--", label="ground truth")
    if len(trajectory):
        _draw_trajectory(axes, trajectory)
    _draw_landmarks(axes, snapshot, trajectory)
    for number, obj in enumerate(truth_objects or []):
        axes.plot(
            *obj["position"][:2],
            marker="x",
            color="0.35",
            ms=7,
            ls="none",
            label="true object" if number == 0 else None,
        )
    if snapshot.get("pose"):
        _draw_latest_pose(axes, snapshot["pose"])
    return _finish(figure, axes, title, out)


def _draw_trajectory(axes, trajectory: np.ndarray) -> None:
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


def _draw_latest_pose(axes, pose: dict) -> None:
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


def _finish(figure, axes, title: str, out: Path) -> list[Path]:
    handles, labels = axes.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    axes.legend(unique.values(), unique.keys(), loc="best", fontsize=8)
    axes.set_aspect("equal", adjustable="datalim")
    axes.set_xlabel("east (m)")
    axes.set_ylabel("north (m)")
    axes.set_title(title)
    axes.grid(True, lw=0.3)
    written = []
    for suffix in (".png", ".svg"):
        path = Path(out).with_suffix(suffix)
        figure.savefig(path, dpi=120, bbox_inches="tight")
        written.append(path)
    plt.close(figure)
    return written


def _draw_landmarks(axes, snapshot: dict, trajectory: np.ndarray) -> None:
    positions = {}
    for landmark in snapshot.get("landmarks", []):
        static = landmark["state"] == "static"
        color = STATIC_TURQUOISE if static else MOVING_PURPLE
        xy = np.array(landmark["position"][:2])
        positions[f"l{landmark['id']}"] = xy
        axes.plot(
            *xy,
            "o",
            color=color,
            ms=8,
            mec="k",
            mew=0.5,
            label="static landmark" if static else "moving landmark",
        )
        axes.add_patch(
            covariance_ellipse(
                xy, np.array(landmark["covariance"])[:2, :2], fill=False, ec="0.3", lw=0.8
            )
        )
        if not static:
            velocity = landmark["velocity"]
            axes.arrow(*xy, velocity[0] * 5, velocity[1] * 5, color=color, width=0.3)
        axes.annotate(
            f"{landmark['class']} #{landmark['id']}",
            xy,
            textcoords="offset points",
            xytext=(6, -10),
            fontsize=7,
        )
    graph = snapshot.get("graph")
    if not graph or not len(trajectory):
        return
    for edge in graph["edges"]:
        if edge["type"] == "odometry-odometry" or edge["to"] not in positions:
            continue
        start, end = trajectory[int(edge["from"][1:]), 1:3], positions[edge["to"]]
        static = edge["type"] == "odometry-static"
        axes.plot(
            [start[0], end[0]],
            [start[1], end[1]],
            lw=0.3,
            alpha=0.5,
            color=EDGE_ORANGE if static else EDGE_RED,
            label="odometry-static edges" if static else "odometry-moving edges",
        )
