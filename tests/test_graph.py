"""The iSAM2 graph's factorization: Cholesky by default, QR where Cholesky cannot."""

import pickle

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, X

from slam.config import EstimatorConfig
from slam.graph import Graph

LOOSE = gtsam.noiseModel.Isotropic.Sigma(6, 1e3)
ODOMETRY = gtsam.noiseModel.Isotropic.Sigma(6, 1.0)
# A bias random walk this tight beside a 1e3 prior squares past double precision in the
# Hessian Cholesky factors (condition ~1e24); QR works on the square root (~1e12).
TIGHT = gtsam.noiseModel.Isotropic.Sigma(6, 1e-9)


SENSOR_WALK = gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)  # a bias random walk a sensor has
SENSOR_BIAS = gtsam.noiseModel.Isotropic.Sigma(6, 0.1)  # and its prior


def _step(k: int, walk=TIGHT, bias_prior=LOOSE) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """Keyframe k of a chain of poses and biases; k = 0 holds the priors."""
    factors, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    bias = gtsam.imuBias.ConstantBias()
    if k == 0:
        factors.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), LOOSE))
        factors.add(gtsam.PriorFactorConstantBias(B(0), bias, bias_prior))
    else:
        step = gtsam.Pose3(gtsam.Rot3.Yaw(0.1), np.array([1.0, 0.0, 0.0]))
        factors.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), step, ODOMETRY))
        factors.add(gtsam.BetweenFactorConstantBias(B(k - 1), B(k), bias, walk))
    values.insert(X(k), gtsam.Pose3(gtsam.Rot3(), np.array([0.9 * k, 0.1, 0.0])))
    values.insert(B(k), bias)
    return factors, values


def _update(graph: Graph, k: int) -> bool:
    """Keyframe k into `graph` as the estimator does it; whether it refactored with QR."""
    factors, values = _step(k)
    before = graph.refactorizations
    graph.update(factors, values)
    graph.commit(factors, values)
    return graph.refactorizations > before


def test_cholesky_that_cannot_refactors_with_qr_and_estimates_as_qr_does():
    cholesky, qr = Graph(EstimatorConfig()), Graph(EstimatorConfig(factorization="qr"))
    assert cholesky.cholesky and not qr.cholesky
    refactored = [_update(cholesky, k) for k in range(20)]
    assert not any(_update(qr, k) for k in range(20))
    assert refactored.count(True) == 1, "refactored once, then QR holds"
    assert cholesky.factorization == "QR" and cholesky.isam.getFactorsUnsafe().size() == 2 * 20
    for k in range(20):
        a, b = cholesky.smoothed().atPose3(X(k)), qr.smoothed().atPose3(X(k))
        assert a.equals(b, 1e-6)


def test_a_restart_tries_cholesky_again_until_it_has_failed_twice():
    graph = Graph(EstimatorConfig())
    for k in range(5):
        _update(graph, k)
    assert graph.factorization == "QR"
    assert graph.refactorizations == 1
    graph.rebuild()  # the same ill-conditioned factors: Cholesky fails again, QR takes them
    assert graph.factorization == "QR" and graph.refactorizations == 2
    graph.rebuild()  # failed twice: straight to QR
    assert graph.factorization == "QR" and graph.refactorizations == 2
    assert np.isfinite(graph.smoothed().atPose3(X(4)).translation()).all()


def test_a_well_conditioned_graph_stays_cholesky_through_a_rebuild():
    graph = Graph(EstimatorConfig())
    for k in range(5):
        factors, values = _step(k, walk=SENSOR_WALK, bias_prior=SENSOR_BIAS)
        graph.update(factors, values)
        graph.commit(factors, values)
    graph.rebuild()
    assert graph.factorization == "CHOLESKY"


@pytest.mark.parametrize("factorization", ["cholesky", "qr"])
def test_a_checkpointed_graph_restores_its_factorization(factorization):
    graph = Graph(EstimatorConfig(factorization=factorization))
    for k in range(5):
        _update(graph, k)
    restored = pickle.loads(pickle.dumps(graph))
    assert restored.factorization == graph.factorization == "QR"
    assert restored.refactorizations == graph.refactorizations


def test_a_marginal_cholesky_cannot_take_is_taken_with_qr_in_place():
    """An update Cholesky takes, then a marginal it cannot: QR answers it, the factors keep
    their numbering (a later removal by index removes the right one)."""
    graph = Graph(EstimatorConfig())
    factors, values = _step(0, walk=SENSOR_WALK, bias_prior=SENSOR_BIAS)
    graph.update(factors, values)
    graph.commit(factors, values)
    shaky = gtsam.NonlinearFactorGraph()
    shaky.add(gtsam.BetweenFactorPose3(X(0), X(1), gtsam.Pose3(), ODOMETRY))
    shaky.add(gtsam.BetweenFactorConstantBias(B(0), B(1), gtsam.imuBias.ConstantBias(), TIGHT))
    new = gtsam.Values()
    new.insert(X(1), gtsam.Pose3())
    new.insert(B(1), gtsam.imuBias.ConstantBias())
    graph.update(shaky, new)
    graph.commit(shaky, new)
    covariance = graph.marginal_covariance(B(1))
    assert np.all(np.isfinite(covariance)) and np.all(np.diag(covariance) > 0)
    assert graph.factorization == "QR" and graph.refactorizations >= 1
    graph.remove([2], gtsam.NonlinearFactorGraph())  # X0-X1: X1 keeps only what holds it
    assert graph.isam.getFactorsUnsafe().exists(3) and not graph.isam.getFactorsUnsafe().exists(2)
