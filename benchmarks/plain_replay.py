"""The baseline "plain GTSAM on the same factors": asv-slam's own factor stream replayed through a
bare iSAM2 loop.

`Graph.tape` records every call the estimator makes into iSAM2 (each update's new factors and
values, the factors it removes, each fresh iSAM2 after a rebuild or a marginalization). Replayed
here with the same `ISAM2Params`, and after each update the newest pose read back as any online
loop reads it (GTSAM's examples: `calculateEstimatePose3` on the latest key), it costs what
iSAM2 itself costs on that graph. The estimator's time beyond it is everything around iSAM2:
validation, association and its marginals, prediction, bookkeeping.
"""

from __future__ import annotations

import time

import gtsam

from slam.estimator import Estimator

POSE = ord("x")  # gtsam.symbol_shorthand.X's character


def recording(estimator: Estimator) -> Estimator:
    """`estimator` with its graph's tape on; call before it takes its first measurement."""
    estimator.graph.tape = []
    return estimator


def replay_seconds(estimator: Estimator) -> float:
    """Seconds (wall clock) the plain iSAM2 loop takes on `estimator`'s tape."""
    started = time.perf_counter()
    replay(estimator)
    return time.perf_counter() - started


def replay(estimator: Estimator) -> gtsam.ISAM2:
    """The plain iSAM2 loop on `estimator`'s tape; the iSAM2 it ends with."""
    graph = estimator.graph
    params, tape = graph.isam_params(graph.config.factorization.upper()), graph.tape
    if tape is None:
        raise ValueError("the estimator's graph kept no tape: wrap it in recording() first")
    isam = gtsam.ISAM2(params)
    for call in tape:
        if call[0] == "new":  # the estimator's iSAM2 started again, with this factorization
            params.setFactorization(call[1])
            isam = gtsam.ISAM2(params)
            continue
        _, factors, values, removed = call
        try:
            isam.update(factors, values, removed)
        except RuntimeError:  # the estimator's update failed the same way and was rolled back
            continue
        newest = _newest_pose(values)
        if newest is not None:
            isam.calculateEstimatePose3(newest)
    return isam


def _newest_pose(values: gtsam.Values) -> int | None:
    keys = values.keys()  # a KeyVector: gtsam.Values is not iterable
    poses = [key for key in keys if gtsam.Symbol(key).chr() == POSE]
    return max(poses, key=lambda key: gtsam.Symbol(key).index()) if poses else None
