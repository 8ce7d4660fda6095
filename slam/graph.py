"""The iSAM2 graph and what it has accepted: one update at a time, a rebuild when one fails.

Only the new factors of each update go to `ISAM2.update` (re-adding old ones would count their
information twice); every accepted factor is also kept here, so a failed update can be dropped by
rebuilding iSAM2 from the factors accepted before it.
"""

from __future__ import annotations

import logging

import gtsam

from slam.config import EstimatorConfig

log = logging.getLogger(__name__)


class Graph:
    """iSAM2 plus the accepted factors and the initial guesses of every accepted variable."""

    def __init__(self, config: EstimatorConfig) -> None:
        self.config = config
        self.isam = self._new_isam()
        self._accepted = gtsam.NonlinearFactorGraph()
        self._guesses = gtsam.Values()
        self.updates = 0  # iSAM2 updates so far: the version of everything derived from it
        self._smoothed: tuple[int, gtsam.Values | None] = (-1, None)

    def update(
        self, factors: gtsam.NonlinearFactorGraph, values: gtsam.Values
    ) -> tuple[gtsam.ISAM2Result, int]:
        """One iSAM2 update; returns its result and where its factors will sit among the
        accepted ones once committed. Raises RuntimeError when iSAM2 cannot solve."""
        return self.isam.update(factors, values), self._accepted.size()

    def commit(self, factors: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
        """The last update is known good (its marginals were computed): keep its factors."""
        self._accepted.push_back(factors)
        self._guesses.insert(values)
        self.updates += 1

    def rebuild(self) -> None:
        """Drop the uncommitted update: a new iSAM2 from every factor accepted so far."""
        self.isam = self._new_isam()
        # Initial guesses of every accepted variable are enough to relinearize from.
        self.isam.update(self.accepted_factors(), self._guesses)
        self.updates += 1

    def remove(
        self, isam_indices: list[int], positions: list[int], replacement: gtsam.NonlinearFactorGraph
    ) -> None:
        """Take factors out (iSAM2 indices and positions among the accepted) and add others."""
        self.isam.update(replacement, gtsam.Values(), isam_indices)
        for position in positions:
            self._accepted.remove(position)
        self._accepted.push_back(replacement)
        self.updates += 1

    def joint_marginal(self, keys: list[int]) -> gtsam.JointMarginal:
        """The joint marginal covariance of `keys`. It leaves shortcuts cached on the Bayes
        tree's cliques, and every later update walks them to delete them (a 100-buoy field's
        update p50: 2.2 ms with them, 1.3 without): they are dropped at once."""
        joint = self.isam.jointMarginalCovariance(gtsam.KeyVector(keys))
        self.isam.deleteCachedShortcuts()
        return joint

    def accepted_factors(self) -> gtsam.NonlinearFactorGraph:
        """Every factor in the graph now: removed (moving-landmark) factors leave holes."""
        accepted = gtsam.NonlinearFactorGraph()
        for index in range(self._accepted.size()):
            if self._accepted.exists(index):
                accepted.push_back(self._accepted.at(index))
        return accepted

    def smoothed(self) -> gtsam.Values:
        # A full back-substitution: the per-update estimate stops where the wildfire threshold
        # says changes are small, and those small changes add up along a long graph.
        if self._smoothed[0] != self.updates:
            self._smoothed = (self.updates, self.isam.calculateBestEstimate())
        return self._smoothed[1]

    def _new_isam(self) -> gtsam.ISAM2:
        params = gtsam.ISAM2Params()
        # Bias random walks (~1e-6) beside metre-level GPS make the Hessian too ill-conditioned
        # for Cholesky (IndeterminateSystem at b0); QR works on the square-root information.
        params.setFactorization("QR")
        params.setRelinearizeThreshold(self.config.relinearize_threshold)
        params.relinearizeSkip = self.config.relinearize_skip
        # Check for relinearization only where the update reached, not all of a 10k-keyframe
        # graph.
        params.enablePartialRelinearizationCheck = True
        return gtsam.ISAM2(params)
