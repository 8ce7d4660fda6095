"""A bounded graph: keyframes that fall out of the window become a summary. No I/O.

The old keyframes' variables are eliminated from the factors that touch them (a Schur complement
at the current estimate). What remains is one Gaussian on what they shared with the rest of the
graph: the oldest kept keyframe's state and every landmark they observed. That Gaussian is dense,
since the trajectory ties every landmark to every other, and kept whole it would put all landmarks
in one clique at the root of the Bayes tree, which every update refactors. It is kept as
independent blocks of its marginal instead: the kept keyframe's state (pose, velocity, bias) and
each landmark, each with its exact marginal mean and covariance from the summary.

The trade-off (docs/estimator.md, "A bounded graph"): each block is exactly what the old factors
say about its variables, but the correlations between blocks are dropped. A vessel that re-sees
one old landmark is corrected by it as it should be; re-seeing several at once, it takes their
shared error (the old trajectory's drift) as independent and is slightly more confident than the
full graph would be, the price of update time that does not grow with the map's history.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from slam.frames import pose_from
from slam.placement import PoseEstimate

# Information added on the summary's diagonal before it is inverted: directions the old factors
# do not observe (a planar landmark's height, held by a prior that stays in the graph) come out
# with a variance of 1e8 instead of a singular matrix.
_UNOBSERVED_INFORMATION = 1e-8


@dataclass
class Summary:
    """The factors that stand in for what was marginalized, and the keys each one holds."""

    factors: gtsam.NonlinearFactorGraph
    keys: list[list[int]]

    def index_of_keys(self) -> dict[int, int]:
        """Each variable's summary factor (its index among the summary's factors)."""
        return {key: i for i, block in enumerate(self.keys) for key in block}


def summarize(
    old_factors: gtsam.NonlinearFactorGraph,
    old_keys: list[int],
    estimate: gtsam.Values,
    is_landmark,
) -> Summary:
    """Marginalize `old_keys` out of `old_factors` (every factor that touches them) at
    `estimate`; `is_landmark(key)` says which of the remaining keys get a block each."""
    linear = old_factors.linearize(estimate)
    ordering = gtsam.Ordering()
    for key in old_keys:
        ordering.push_back(key)
    _, remaining = linear.eliminatePartialMultifrontal(ordering)
    separator = sorted(set(remaining.keys()))
    if not separator:
        return Summary(gtsam.NonlinearFactorGraph(), [])
    mean, covariance, offsets = _marginal(remaining, separator, estimate)
    state = [key for key in separator if not is_landmark(key)]
    blocks = ([state] if state else []) + [[key] for key in separator if is_landmark(key)]
    factors = gtsam.NonlinearFactorGraph()
    for block in blocks:
        factors.add(_block_prior(block, mean, covariance, offsets, estimate))
    return Summary(factors, blocks)


def _marginal(remaining: gtsam.GaussianFactorGraph, separator: list[int], estimate: gtsam.Values):
    """The summary's mean (as a tangent offset from `estimate`) and covariance, and where each
    key's coordinates start in them."""
    ordering = gtsam.Ordering()
    for key in separator:
        ordering.push_back(key)
    information, vector = remaining.hessian(ordering)
    information = information + _UNOBSERVED_INFORMATION * np.eye(len(information))
    covariance = np.linalg.inv(information)
    covariance = 0.5 * (covariance + covariance.T)
    zero = estimate.zeroVectors()
    offsets, start = {}, 0
    for key in separator:
        offsets[key] = (start, start + len(zero.at(key)))
        start = offsets[key][1]
    return covariance @ vector.ravel(), covariance, offsets


def _block_prior(block, mean, covariance, offsets, estimate) -> gtsam.LinearContainerFactor:
    """A Gaussian prior on `block`'s keys with their marginal mean and covariance, as a linear
    factor on the tangent space at `estimate` (R^T R = information, R dx = R mean)."""
    index = np.concatenate([np.arange(*offsets[key]) for key in block])
    information = np.linalg.inv(covariance[np.ix_(index, index)])
    upper = np.linalg.cholesky(0.5 * (information + information.T)).T
    right = upper @ mean[index]
    terms, column = [], 0
    for key in block:
        width = offsets[key][1] - offsets[key][0]
        terms.extend([key, upper[:, column : column + width]])
        column += width
    if len(block) > 3:  # JacobianFactor's constructors: a keyframe's pose, velocity and bias
        raise ValueError(f"a summary block of {len(block)} variables")
    unit = gtsam.noiseModel.Unit.Create(len(index))
    linear = gtsam.JacobianFactor(*terms, right, unit)
    # It keeps the linearization point of its own keys only.
    return gtsam.LinearContainerFactor(linear, estimate)


def is_landmark(key: int) -> bool:
    return gtsam.Symbol(key).chr() == ord("l")


class BoundedHistory:
    """Which keyframes the graph still holds, and the poses of those marginalized (their last
    smoothed estimate, as position and quaternion: a day at three keyframes a second is 15 MB)."""

    def __init__(self, window: float | None) -> None:
        self.window = window  # s of keyframes kept in full; None: all
        self.first_kept = 0  # the oldest keyframe still in the graph
        self._poses: list[np.ndarray] = []  # chunks of (n, 7): pose_rows
        self.marginalizations: list[tuple[int, float]] = []  # (keyframes, seconds it took)
        self._retry_after = float("-inf")  # s since epoch: after a failed marginalization

    def cut(self, stamps: list[float]) -> int | None:
        """The first keyframe to keep, once the graph spans a quarter more than the window (a
        marginalization restarts iSAM2, so it is done in batches); None: not yet."""
        if self.window is None or stamps[-1] - stamps[self.first_kept] <= _SLACK * self.window:
            return None
        if stamps[-1] < self._retry_after:
            return None
        cut = min(int(np.searchsorted(stamps, stamps[-1] - self.window)), len(stamps) - 2)
        return cut if cut > self.first_kept else None

    def keep(self, poses: list[gtsam.Pose3], seconds: float) -> None:
        """`poses` (the next keyframes in order) were marginalized in `seconds`."""
        self._poses.append(pose_rows(poses))
        self.first_kept += len(poses)
        self.marginalizations.append((len(poses), seconds))

    def failed(self, stamp: float) -> None:
        """Marginalizing failed at `stamp`: the graph grows for another quarter window."""
        self._retry_after = stamp + (_SLACK - 1.0) * self.window

    def marginalized_poses(self) -> list[gtsam.Pose3]:
        if not self._poses:
            return []
        return [pose_of(row) for row in np.concatenate(self._poses)]


_SLACK = 1.25


class OnlineEstimates:
    """Each keyframe's online estimate (its state as the update that added it left it), oldest
    first, as a sequence of PoseEstimates. The newest `recent` are kept as they are; older ones
    are packed (stamp, keyframe, position and quaternion, velocity, the covariance's upper
    triangle in float32): 180 bytes a keyframe instead of about 900, a day's mission at three
    keyframes a second 47 MB instead of 230."""

    def __init__(self, recent: int = 1024) -> None:
        self.recent = recent
        self._newest: list[PoseEstimate] = []
        self._packed: list[dict[str, np.ndarray]] = []
        self._packed_count = 0

    def append(self, estimate: PoseEstimate) -> None:
        self._newest.append(estimate)
        if len(self._newest) >= 2 * self.recent:
            self._packed.append(_pack(self._newest[: self.recent]))
            self._packed_count += self.recent
            del self._newest[: self.recent]

    def pop(self) -> PoseEstimate:
        if not self._newest:
            self._unpack_last()
        return self._newest.pop()

    def truncate(self, keyframes: int) -> None:
        """Only the estimates of keyframes before `keyframes` stay (a roll-back)."""
        while self._packed and self._packed[-1]["keyframe"][-1] >= keyframes:
            self._unpack_last()
        self._newest = [p for p in self._newest if p.keyframe < keyframes]

    def _unpack_last(self) -> None:
        chunk = self._packed.pop()
        self._packed_count -= len(chunk["stamp"])
        self._newest[:0] = _unpack(chunk)

    def __len__(self) -> int:
        return self._packed_count + len(self._newest)

    def __iter__(self):
        for chunk in self._packed:
            yield from _unpack(chunk)
        yield from self._newest

    def __getitem__(self, index):
        if isinstance(index, int) and -len(self._newest) <= index < 0:
            return self._newest[index]
        return list(self)[index]


_UPPER = np.triu_indices(6)


def _pack(estimates: list[PoseEstimate]) -> dict[str, np.ndarray]:
    covariances = np.array([p.covariance for p in estimates])
    return {
        "stamp": np.array([p.stamp for p in estimates]),
        "keyframe": np.array([p.keyframe for p in estimates], dtype=np.int64),
        "pose": pose_rows([p.pose for p in estimates]),
        "velocity": np.array([p.velocity for p in estimates], dtype=float).reshape(-1, 3),
        "covariance": covariances[:, _UPPER[0], _UPPER[1]].astype(np.float32),
    }


def _unpack(chunk: dict[str, np.ndarray]) -> list[PoseEstimate]:
    estimates = []
    for stamp, keyframe, pose, velocity, upper in zip(
        chunk["stamp"],
        chunk["keyframe"],
        chunk["pose"],
        chunk["velocity"],
        chunk["covariance"],
        strict=True,
    ):
        covariance = np.zeros((6, 6))
        covariance[_UPPER] = upper
        covariance = covariance + np.triu(covariance, 1).T
        estimates.append(
            PoseEstimate(float(stamp), pose_of(pose), velocity, covariance, int(keyframe))
        )
    return estimates


def pose_rows(poses: list[gtsam.Pose3]) -> np.ndarray:
    """Poses as rows of position (m) and quaternion (x, y, z, w)."""
    rows = [[*pose.translation(), *pose.rotation().toQuaternion().coeffs()] for pose in poses]
    return np.array(rows, dtype=float).reshape(-1, 7)


def pose_of(row: np.ndarray) -> gtsam.Pose3:
    return pose_from(row[:3], row[3:])
