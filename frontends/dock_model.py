"""The learned dock model: the descriptor it reads from a cluster, and its ONNX runner.

Training (`python -m frontends.train.docks_model`) and the detector share `describe`, so what
the model was trained on is what it sees. The model says what it is in its ONNX metadata
(`classes`, `descriptor`, `cells`, `cell`, per-class footprint residual covariances), so a
model and a detector that disagree about the input are refused at load.

The cluster frame: the footprint's major and minor axes, each pointed away from the sensor
(the frame may be mirrored; a dock's footprint is symmetric under it). In it the unseen part
of a dock is always on the positive side, which is what lets a model place the centre of a dock
it sees only the near faces of."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from slam.errors import ConfigError

if TYPE_CHECKING:
    from frontends.docks import DockCluster

DESCRIPTOR = "dock-descriptor/1"
NO_DOCK = "none"
SHIPPED_MODEL = Path(__file__).resolve().parent / "models" / "docks.onnx"
RULE_CLASSES = ("dock_t", "dock_u", "dock_straight", "unknown")
SCALARS = (
    "length",
    "width",
    "height",
    "log_points",
    "range",
    "major_along_sight",
    "occupancy",
    "band_left",
    "band_middle",
    "band_right",
    "end_first",
    "end_last",
    "segments",
    "segment_1",
    "segment_2",
    "segment_3",
    "perpendicular_pairs",
    "parallel_separation",
    "height_max",
    "height_mean",
    "height_p90",
    "noise_sigma",
    *(f"rule_{name}" for name in RULE_CLASSES),
)
MIN_FACE = 2.0  # m: a face this long orients the cluster frame
FOOTPRINT = ("offset_x", "offset_y", "log_length", "log_width", "cos_2yaw", "sin_2yaw")


def cluster_frame(cluster: DockCluster) -> tuple[np.ndarray, np.ndarray]:
    """The cluster frame's origin (2,), the centre of the points' bounding box in it, and its
    axes (2x2, columns): the longest visible face's direction and its normal (the footprint's
    principal axes where no face is long enough), each pointed away from the sensor. Docks are
    built square: aligned with a face, the grids keep their arms in rows and columns."""
    longest = cluster.segments[0] if cluster.segments else None
    if longest is not None and longest.length >= MIN_FACE:
        major = longest.direction
        axes = np.column_stack([major, [-major[1], major[0]]])
    else:
        axes = cluster.axes
    xy = cluster.cloud[:, :2]
    signs = np.where(xy.mean(axis=0) @ axes >= 0, 1.0, -1.0)
    axes = axes * signs
    local = xy @ axes
    origin = axes @ ((local.min(axis=0) + local.max(axis=0)) / 2)
    return origin, axes


def describe(
    cluster: DockCluster,
    rule_class: str,
    noise_sigma: float,
    cells: int,
    cell: float,
    frame: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """The model's input: an occupancy and a height grid (cells x cells of `cell` m, centred
    on the frame's origin, in the cluster frame), their row and column profiles and the scalars
    of `SCALARS`, float32. `frame`: the cluster's (`cluster_frame`), if already taken."""
    origin, axes = frame or cluster_frame(cluster)
    local = (cluster.cloud[:, :2] - origin) @ axes
    index = np.floor(local / cell + cells / 2).astype(int)
    inside = np.all((index >= 0) & (index < cells), axis=1)
    occupancy = np.zeros((cells, cells), dtype=np.float32)
    height = np.zeros((cells, cells), dtype=np.float32)
    i, j = index[inside, 0], index[inside, 1]
    occupancy[i, j] = 1.0
    np.maximum.at(height, (i, j), np.clip(cluster.heights[inside], 0.0, 10.0).astype(np.float32))
    size = np.ptp(local, axis=0)
    return np.concatenate(
        [
            occupancy.ravel(),
            height.ravel(),
            occupancy.mean(axis=1),
            occupancy.mean(axis=0),
            size,
            _scalars(cluster, rule_class, noise_sigma),
        ]
    ).astype(np.float32)


def descriptor_width(cells: int) -> int:
    return 2 * cells**2 + 2 * cells + 2 + len(SCALARS)


def _scalars(cluster: DockCluster, rule_class: str, noise_sigma: float) -> np.ndarray:
    faces = cluster.segments
    lengths = [f.length for f in faces[:3]] + [0.0] * (3 - min(len(faces), 3))
    perpendicular = separation = 0.0
    for k, a in enumerate(faces):
        for b in faces[k + 1 :]:
            cosine = abs(float(a.direction @ b.direction))
            if cosine < 0.4:
                perpendicular += 1
            elif cosine > 0.94:
                normal = np.array([-a.direction[1], a.direction[0]])
                separation = max(separation, abs(float((b.center - a.center) @ normal)))
    distance = float(np.linalg.norm(cluster.center[:2]))
    sight = cluster.center[:2] / max(distance, 1e-6)
    heights = cluster.heights
    values = [
        *cluster.extent,
        np.log(cluster.points),
        distance,
        abs(float(cluster.axes[:, 0] @ sight)),
        cluster.occupancy,
        *cluster.bands,
        *cluster.ends,
        len(faces),
        *lengths,
        perpendicular,
        separation,
        heights.max(),
        heights.mean(),
        np.percentile(heights, 90),
        noise_sigma,
        *(float(rule_class == name) for name in RULE_CLASSES),
    ]
    return np.asarray(values, dtype=np.float32)


@dataclass(frozen=True)
class DockEstimate:
    """What the model makes of one cluster, in the levelled sensor frame."""

    object_class: str  # a dock class, or NO_DOCK
    confidence: float
    center: np.ndarray  # (2,) m, the footprint's centre
    yaw: float  # rad, the footprint's major axis (modulo pi)
    length: float  # m
    width: float  # m
    covariance: np.ndarray  # 2x2 m^2, of the centre


class OnnxDockModel:
    """A trained dock model exported to ONNX, run with onnxruntime on one core: input
    `features` (1, F) float32 (`describe`), outputs `probabilities` (1, C) over its `classes`
    and `footprint` (1, 6) (`FOOTPRINT`, in the cluster frame)."""

    def __init__(self, path: str | Path) -> None:
        import onnxruntime  # only needed with a model

        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = options.inter_op_num_threads = 1
        try:
            self.session = onnxruntime.InferenceSession(
                str(path), options, providers=["CPUExecutionProvider"]
            )
        except Exception as error:  # onnxruntime raises its own unrelated exception types
            raise ConfigError(f"dock model {str(path)!r} does not load: {error}") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        if meta.get("descriptor") != DESCRIPTOR:
            raise ConfigError(
                f"dock model {str(path)!r} reads {meta.get('descriptor')!r}, this detector "
                f"describes clusters as {DESCRIPTOR!r}"
            )
        self.classes = json.loads(meta["classes"])
        self.cells, self.cell = int(meta["cells"]), float(meta["cell"])
        self.covariances = {k: np.array(v) for k, v in json.loads(meta["covariances"]).items()}
        width = self.session.get_inputs()[0].shape[-1]
        if width != descriptor_width(self.cells):
            raise ConfigError(
                f"dock model {str(path)!r} takes {width} features, the descriptor has "
                f"{descriptor_width(self.cells)}"
            )
        self.input_name = self.session.get_inputs()[0].name

    def estimate(self, cluster: DockCluster, rule_class: str, noise_sigma: float) -> DockEstimate:
        origin, axes = frame = cluster_frame(cluster)
        features = describe(cluster, rule_class, noise_sigma, self.cells, self.cell, frame)
        probabilities, footprint = self.session.run(
            ["probabilities", "footprint"], {self.input_name: features[None]}
        )
        scores = np.asarray(probabilities, dtype=float).ravel()
        best = int(np.argmax(scores))
        offset_x, offset_y, log_length, log_width, cos2, sin2 = np.asarray(
            footprint, dtype=float
        ).ravel()
        local_yaw = 0.5 * np.arctan2(sin2, cos2)
        major = axes @ np.array([np.cos(local_yaw), np.sin(local_yaw)])
        object_class = self.classes[best]
        spread = self.covariances.get(object_class, self.covariances[NO_DOCK])
        return DockEstimate(
            object_class,
            float(scores[best]),
            origin + axes @ np.array([offset_x, offset_y]),
            float(np.arctan2(major[1], major[0])),
            float(np.exp(log_length)),
            float(np.exp(log_width)),
            axes @ spread @ axes.T,
        )
