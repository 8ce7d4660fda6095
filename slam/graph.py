"""The iSAM2 graph and what it has accepted: one update at a time, a rebuild when one fails.

Only the new factors of each update go to `ISAM2.update` (re-adding old ones would count their
information twice); every accepted factor is also kept here, so a failed update can be dropped by
rebuilding iSAM2 from the factors accepted before it. A factor's index in iSAM2 is its position
among the accepted ones; a rebuild or a marginalization renumbers both alike and says how.

A graph pickles (a checkpoint): its factors as gtsam serializes them, or for those it cannot (a
CustomFactor) the recipe they were built from; iSAM2 starts again from them at the same
linearization point, so the estimate goes on as it would have.

iSAM2 factors with Cholesky unless the config says QR. Where Cholesky finds the system
indeterminate, in an update or a marginal, the graph refactors with QR (`_with_qr_fallback`: the
factors keep their numbering) and stays so until its next restart (a marginalization or a
rebuild), which tries Cholesky again, unless it has failed twice.

A graph can also keep a tape of every call it makes into iSAM2 (`tape`), so that a benchmark can
replay the same factor stream through a plain iSAM2 loop and tell iSAM2's own cost from
everything around it.
"""

from __future__ import annotations

import logging

import gtsam
import numpy as np

from slam.config import EstimatorConfig, RelinearizeThresholds
from slam.window import Summary, summarize

log = logging.getLogger(__name__)

CHOLESKY_FAILURES = 2  # Cholesky failures after which the graph keeps QR (Graph._factorizations)
VIRTUAL_BIAS_CHARACTER = "c"  # the key character of the virtual IMU's bias (slam.keyframes)


class Graph:
    """iSAM2 plus the accepted factors and the initial guesses of every accepted variable."""

    def __init__(self, config: EstimatorConfig) -> None:
        self.config = config
        self.factorization = config.factorization.upper()  # the present iSAM2's: gtsam's names
        self.refactorizations = 0  # times Cholesky failed and QR took over
        self._in_flight: tuple | None = None  # the update made and not yet committed
        self.isam = self._new_isam()
        self._isam_updates = 0  # calls of this iSAM2's update: where its relinearization cycle is
        self._accepted = gtsam.NonlinearFactorGraph()
        self._recipes: dict[int, tuple] = {}  # position -> (builder, arguments), see Keyframe
        self._guesses = gtsam.Values()
        self.updates = 0  # iSAM2 updates so far: the version of everything derived from it
        self._smoothed: tuple[int, gtsam.Values | None] = (-1, None)
        # Each iSAM2 call in order when set: ("new", factorization) for a fresh iSAM2, ("update",
        # factors, values, removed factor indices). Not pickled: a restored graph records no more.
        self.tape: list[tuple] | None = None

    def _record(self, *call) -> None:
        if self.tape is not None:
            self.tape.append(call)

    def update(
        self, factors: gtsam.NonlinearFactorGraph, values: gtsam.Values
    ) -> tuple[gtsam.ISAM2Result, int]:
        """One iSAM2 update; returns its result and where its factors will sit among the
        accepted ones once committed. Raises RuntimeError when iSAM2 cannot solve, with QR too
        where Cholesky could not."""
        return self._with_qr_fallback(
            "an update", lambda: self._update(factors, values), failed_update=True
        )

    def _update(
        self, factors: gtsam.NonlinearFactorGraph, values: gtsam.Values
    ) -> tuple[gtsam.ISAM2Result, int]:
        self._isam_updates += 1
        self._record("update", factors, values, [])
        self._in_flight = (factors, values)
        return self.isam.update(factors, values), self._accepted.size()

    def commit(
        self,
        factors: gtsam.NonlinearFactorGraph,
        values: gtsam.Values,
        recipes: dict[int, tuple] | None = None,
    ) -> None:
        """The last update is known good (its marginals were computed): keep its factors (and
        the recipes of those at `recipes`' positions among them: Keyframe.add_rebuildable)."""
        self._in_flight = None
        offset = self._accepted.size()
        self._recipes.update({offset + i: recipe for i, recipe in (recipes or {}).items()})
        self._accepted.push_back(factors)
        self._guesses.insert(values)
        self.updates += 1

    @property
    def cholesky(self) -> bool:
        return self.factorization == "CHOLESKY"

    def _with_qr_fallback(self, what: str, call, failed_update: bool = False):
        """`call()` (on self.isam); where Cholesky fails it, iSAM2 refactored with QR and
        `call()` again. `failed_update`: the call is an update, which the refactoring leaves out."""
        try:
            return call()
        except RuntimeError as error:
            if not self.cholesky:
                raise
            self._cholesky_failed(what, error)
            self._refactor_with_qr(failed_update)
            return call()

    def _refactor_with_qr(self, failed_update: bool) -> None:
        """After Cholesky failed: a new iSAM2 with QR on the accepted factors and the update not
        yet committed (unless it is the one that failed), at the linearization point they had,
        in their positions (holes and all: iSAM2 takes removed factors' empty slots), at the
        same point of its relinearization cycle."""
        point = gtsam.Values(self.isam.getLinearizationPoint())
        factors = gtsam.NonlinearFactorGraph()
        factors.push_back(self._accepted)
        in_flight, self._in_flight = self._in_flight, None if failed_update else self._in_flight
        if in_flight is not None and not failed_update:
            factors.push_back(in_flight[0])
        elif in_flight is not None:  # its variables out too
            for key in in_flight[1].keys():  # noqa: SIM118 (gtsam.Values is not iterable)
                if point.exists(key):
                    point.erase(key)
        cycle = self._isam_updates - failed_update  # a failed update does not count
        self.isam = self._fresh_isam(factors, point, ("QR",))
        self._isam_updates = 1
        self._align_relinearization(cycle)
        self._smoothed = (-1, None)

    def marginal_covariance(self, key: int) -> np.ndarray:
        """The marginal covariance of `key`; with QR where Cholesky cannot."""
        return self._with_qr_fallback("a marginal", lambda: self.isam.marginalCovariance(key))

    def _cholesky_failed(self, where: str, error: RuntimeError) -> None:
        reason = " ".join(str(error).split())[:120]
        log.warning("Cholesky failed in %s (%s): QR from here", where, reason)
        self.refactorizations += 1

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

    def _restart(
        self, first: gtsam.NonlinearFactorGraph, kept: list[int], guesses: gtsam.Values
    ) -> np.ndarray:
        """iSAM2 anew on `first` and then the accepted factors at positions `kept`, with
        Cholesky where it may still be tried and can (`_factorizations`), else QR."""
        accepted = gtsam.NonlinearFactorGraph()
        accepted.push_back(first)
        renumbering = np.full(self._accepted.size(), -1, dtype=np.int64)
        recipes = {}
        for i in kept:
            renumbering[i] = accepted.size()
            if i in self._recipes:
                recipes[accepted.size()] = self._recipes[i]
            accepted.push_back(self._accepted.at(i))
        isam = self._fresh_isam(accepted, guesses, self._factorizations())
        self.isam, self._accepted, self._guesses = isam, accepted, guesses
        self._in_flight = None
        self._recipes, self._isam_updates = recipes, 1
        self.updates += 1
        self._smoothed = (-1, None)
        return renumbering

    def remove(self, indices: list[int], replacement: gtsam.NonlinearFactorGraph) -> None:
        """Take factors out (by index) and add others."""
        self._isam_updates += 1
        self._record("update", replacement, gtsam.Values(), list(indices))
        self.isam.update(replacement, gtsam.Values(), indices)
        for index in indices:
            self._accepted.remove(index)
            self._recipes.pop(index, None)
        self._accepted.push_back(replacement)
        self.updates += 1

    def joint_marginal(self, keys: list[int]) -> gtsam.JointMarginal:
        """The joint marginal covariance of `keys`. It leaves shortcuts cached on the Bayes
        tree's cliques, and every later update walks them to delete them (a 100-buoy field's
        update p50: 2.2 ms with them, 1.3 without): they are dropped at once."""
        joint = self._with_qr_fallback(
            "a joint marginal", lambda: self.isam.jointMarginalCovariance(gtsam.KeyVector(keys))
        )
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

    def __getstate__(self) -> dict:
        factors = [
            None
            if not self._accepted.exists(i)
            else ("recipe", self._recipes[i])
            if i in self._recipes
            else ("factor", self._accepted.at(i))
            for i in range(self._accepted.size())
        ]
        return {
            "config": self.config,
            "updates": self.updates,
            "isam_updates": self._isam_updates,
            "factors": factors,
            "guesses": self._guesses,
            "factorization": self.factorization,
            "refactorizations": self.refactorizations,
            "linearization": self.isam.getLinearizationPoint(),
        }

    def __setstate__(self, state: dict) -> None:
        """The graph as pickled, its holes closed up: `restored` says how the factors moved."""
        self.__init__(state["config"])
        self.refactorizations = state["refactorizations"]
        self.restored = np.full(len(state["factors"]), -1, dtype=np.int64)
        for i, entry in enumerate(state["factors"]):
            if entry is None:
                continue
            self.restored[i] = self._accepted.size()
            if entry[0] == "recipe":
                build, args = entry[1]
                self._recipes[self._accepted.size()] = entry[1]
                self._accepted.add(build(*args))
            else:
                self._accepted.add(entry[1])
        self._guesses = state["guesses"]
        factorizations = tuple(dict.fromkeys((state["factorization"], "QR")))
        self.isam = self._fresh_isam(self._accepted, state["linearization"], factorizations)
        self._isam_updates = 1
        self._align_relinearization(state["isam_updates"])
        self.updates = state["updates"]

    def _align_relinearization(self, updates: int) -> None:
        """Empty updates up to where an iSAM2 of `updates` calls stood in its relinearization
        cycle (every `relinearize_skip`-th update relinearizes), so the next updates relinearize
        as its would."""
        skip = self.config.relinearize_skip
        while self._isam_updates % skip != updates % skip:
            self.isam.update()
            self._isam_updates += 1

    def _factorizations(self) -> tuple[str, ...]:
        """What a restart tries: Cholesky (where configured) until it has failed
        `CHOLESKY_FAILURES` times, then QR for good: each failure costs a refactorization of the
        window, and a graph that fails twice (an IMU's biases) fails again."""
        if self.config.factorization == "qr" or self.refactorizations >= CHOLESKY_FAILURES:
            return ("QR",)
        return ("CHOLESKY", "QR")

    def _fresh_isam(
        self, factors: gtsam.NonlinearFactorGraph, values: gtsam.Values, factorizations
    ) -> gtsam.ISAM2:
        """A new iSAM2 that has taken `factors` at `values`, with the first factorization of
        `factorizations` that can; raises RuntimeError when none can, with nothing changed."""
        *fallible, last = factorizations
        for factorization in fallible:
            try:
                return self._isam_on(factorization, factors, values)
            except RuntimeError as error:
                self._cholesky_failed("a restart", error)
        return self._isam_on(last, factors, values)

    def _isam_on(
        self, factorization: str, factors: gtsam.NonlinearFactorGraph, values: gtsam.Values
    ) -> gtsam.ISAM2:
        isam = gtsam.ISAM2(self.isam_params(factorization))
        if self.tape is not None:  # copies: both grow as later updates are committed
            replayed = gtsam.NonlinearFactorGraph()
            replayed.push_back(factors)
            self._record("new", factorization)
            self._record("update", replayed, gtsam.Values(values), [])
        isam.update(factors, values)
        self.factorization = factorization
        return isam

    def _new_isam(self) -> gtsam.ISAM2:
        return gtsam.ISAM2(self.isam_params())

    def isam_params(self, factorization: str | None = None) -> gtsam.ISAM2Params:
        """iSAM2's parameters, with `factorization` ("CHOLESKY", "QR"; by default the graph's
        present one)."""
        params = gtsam.ISAM2Params()
        params.setFactorization(factorization or self.factorization)
        params.setRelinearizeThreshold(relinearize_thresholds(self.config.relinearize_thresholds))
        params.relinearizeSkip = self.config.relinearize_skip
        # Check for relinearization only where the update reached, not all of a 10k-keyframe
        # graph.
        params.enablePartialRelinearizationCheck = True
        return params


def relinearize_thresholds(config: RelinearizeThresholds) -> gtsam.ISAM2ThresholdMap:
    thresholds = gtsam.ISAM2ThresholdMap()
    for character, values in threshold_vectors(config).items():
        thresholds.insert((character, values))
    return thresholds


def threshold_vectors(config: RelinearizeThresholds) -> dict[str, np.ndarray]:
    """Per key character, one threshold per tangent component. Every character the estimator
    uses must be there: iSAM2 looks each variable's up without a default."""
    pose = [config.rotation] * 3 + [config.position] * 3  # Pose3's tangent: rotation first
    return {
        character: np.array(values, dtype=float)
        for character, values in (
            ("x", pose),
            ("v", [config.velocity] * 3),
            ("l", [config.landmark] * 3),
            ("b", [config.bias] * 6),
            (VIRTUAL_BIAS_CHARACTER, [config.bias] * 6),
        )
    }
