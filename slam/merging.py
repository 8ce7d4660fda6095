"""Duplicate static landmarks: two map entries that turn out to be one object.

A landmark confirmed while the pose was poorly known (a start without GPS, before the landmarks
fixed the velocity; a return after drift) can be created again beside itself, and from then on
the detections of that object split between the two. Once the graph has pulled them together,
their difference is tested against its joint marginal covariance, and a pair the gate cannot
tell apart is merged: a zero-offset factor ties the two variables (their factors stay where they
are, so nothing already accepted is lost) and the book drops the younger one. No I/O.
"""

from __future__ import annotations

import gtsam
import numpy as np
from gtsam.symbol_shorthand import L
from scipy.spatial import cKDTree
from scipy.stats import chi2

from slam.graph import Graph
from slam.landmarks import Landmark, classes_compatible

SAME_OBJECT_SIGMA = 0.01  # m: the merged pair's offset, zero up to this


def duplicate_pairs(
    graph: Graph,
    landmarks: list[Landmark],
    radius: float,
    probability: float,
    max_sigma: float,
) -> list[tuple[Landmark, Landmark]]:
    """(kept, dropped) pairs of compatible static landmarks within `radius` (m) of each other
    whose difference is known to `max_sigma` (m, horizontally) and accepted as zero by the
    chi-square gate at `probability`; each landmark in one pair at most, the better observed
    one kept. Known only loosely, two objects a metre or two apart (a buoy pair, trees) would
    pass the gate as one."""
    if len(landmarks) < 2 or radius <= 0:
        return []
    positions = np.array([graph.isam.calculateEstimatePoint3(L(lm.id)) for lm in landmarks])
    gate = float(chi2.ppf(probability, 3))
    pairs, used = [], set()
    for i, j in sorted(cKDTree(positions).query_pairs(radius)):
        a, b = landmarks[i], landmarks[j]
        if a.id in used or b.id in used or not classes_compatible(a.object_class, b.object_class):
            continue
        if _difference_statistic(graph, a, b, positions[i] - positions[j], max_sigma) > gate:
            continue
        kept, dropped = (a, b) if a.observations >= b.observations else (b, a)
        pairs.append((kept, dropped))
        used.update((a.id, b.id))
    return pairs


def _difference_statistic(
    graph: Graph, a: Landmark, b: Landmark, offset: np.ndarray, max_sigma: float
) -> float:
    """The offset's normalized square, or inf where the difference is known no better than
    `max_sigma` in the plane (too uncertain to judge)."""
    keys = [L(a.id), L(b.id)]
    joint = graph.joint_marginal(keys)
    cross = joint.at(keys[0], keys[1])
    covariance = joint.at(keys[0], keys[0]) + joint.at(keys[1], keys[1]) - cross - cross.T
    if np.linalg.eigvalsh(covariance[:2, :2])[-1] > max_sigma**2:
        return float("inf")
    try:
        return float(offset @ np.linalg.solve(covariance, offset))
    except np.linalg.LinAlgError:
        return float("inf")  # a degenerate difference: no evidence they are one


def same_object_factor(kept: Landmark, dropped: Landmark) -> gtsam.BetweenFactorPoint3:
    noise = gtsam.noiseModel.Isotropic.Sigma(3, SAME_OBJECT_SIGMA)
    return gtsam.BetweenFactorPoint3(L(kept.id), L(dropped.id), np.zeros(3), noise)
