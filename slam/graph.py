"""The iSAM2 graph and what it has accepted: one update at a time, a rebuild when one fails.

Only the new factors of each update go to `ISAM2.update` (re-adding old ones would count their
information twice); every accepted factor is also kept here, so a failed update can be dropped by
rebuilding iSAM2 from the factors accepted before it. A factor's index in iSAM2 is its position
among the accepted ones; a rebuild or a marginalization renumbers both alike and says how.
"""

from __future__ import annotations

import logging

import gtsam
import numpy as np

from slam.config import EstimatorConfig
from slam.window import Summary, summarize

log = logging.getLogger(__name__)


class Graph:
    """iSAM2 plus the accepted factors and the initial guesses of every accepted variable."""

    def __init__(self, config: EstimatorConfig, with_bias: bool = True) -> None:
        self.config = config
        self.with_bias = with_bias  # whether keyframes carry IMU bias variables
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

    def rebuild(self) -> np.ndarray:
        """Drop the uncommitted update: a new iSAM2 from every factor accepted so far (from
        their initial guesses, enough to relinearize from). Returns the renumbering."""
        kept = [i for i in range(self._accepted.size()) if self._accepted.exists(i)]
        return self._restart(gtsam.NonlinearFactorGraph(), kept, self._guesses)

    def marginalize(self, old_keys: list[int], is_landmark) -> tuple[np.ndarray, Summary]:
        """Eliminate `old_keys` from the graph (slam.window): the factors that touch them become
        a summary, a new iSAM2 starts from it and the rest at the current estimate. Returns the
        renumbering of the remaining factors and the summary (its factors first, from 0)."""
        old_keys = [key for key in old_keys if self.isam.valueExists(key)]
        estimate, old = self.smoothed(), set(old_keys)
        touching, kept = gtsam.NonlinearFactorGraph(), []
        for i in range(self._accepted.size()):
            if not self._accepted.exists(i):
                continue
            factor = self._accepted.at(i)
            if not old.isdisjoint(factor.keys()):
                touching.push_back(factor)
            else:
                kept.append(i)
        summary = summarize(touching, old_keys, estimate, is_landmark)
        guesses = gtsam.Values(estimate)
        for key in old_keys:
            guesses.erase(key)
        return self._restart(summary.factors, kept, guesses), summary

    def _restart(self, first: gtsam.NonlinearFactorGraph, kept: list[int], guesses) -> np.ndarray:
        """iSAM2 anew on `first` and then the accepted factors at positions `kept`."""
        accepted = gtsam.NonlinearFactorGraph()
        accepted.push_back(first)
        renumbering = np.full(self._accepted.size(), -1, dtype=np.int64)
        for i in kept:
            renumbering[i] = accepted.size()
            accepted.push_back(self._accepted.at(i))
        isam = self._new_isam()
        isam.update(accepted, guesses)  # raises before anything here has changed
        self.isam, self._accepted, self._guesses = isam, accepted, guesses
        self.updates += 1
        self._smoothed = (-1, None)
        return renumbering

    def remove(self, indices: list[int], replacement: gtsam.NonlinearFactorGraph) -> None:
        """Take factors out (by index) and add others."""
        self.isam.update(replacement, gtsam.Values(), indices)
        for index in indices:
            self._accepted.remove(index)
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
        # Without them Cholesky holds and is faster (Victoria Park's updates: 5.1 s -> 3.3 s).
        params.setFactorization("QR" if self.with_bias else "CHOLESKY")
        params.setRelinearizeThreshold(self.config.relinearize_threshold)
        params.relinearizeSkip = self.config.relinearize_skip
        # Check for relinearization only where the update reached, not all of a 10k-keyframe
        # graph.
        params.enablePartialRelinearizationCheck = True
        return gtsam.ISAM2(params)
