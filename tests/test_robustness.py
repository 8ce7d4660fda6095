"""GPS outliers, outages, late and shuffled delivery."""

import numpy as np
import pytest

from frontends.sim.scenario import Multipath, Outage
from slam.evaluation import interpolate_poses
from slam.measurements import GpsFix
from slam.validation import GPS_OUTLIER
from tests.factories import errors, estimate, scenario, simulate


def _gps(**gps):
    return {"rate": 10, "grade": "standard", "sigma_horizontal": 1.0, **gps}


@pytest.fixture(scope="module")
def clean_and_multipath():
    runs = [
        simulate(scenario(gps=_gps())),
        simulate(
            scenario(
                gps=_gps(
                    multipath=[
                        Multipath(start=40.0, count=1, offset=(20.0, 0.0, 0.0)),
                        Multipath(start=70.0, count=10, offset=(0.0, 20.0, 0.0)),
                    ]
                )
            )
        ),
    ]
    return [(run, estimate(run)) for run in runs]


def test_outliers_each_refused_with_reason(clean_and_multipath):
    (_, _), (run, estimator) = clean_and_multipath
    outlier_stamps = [
        m.stamp
        for m in run.measurements
        if isinstance(m, GpsFix)
        and (
            40.0 <= m.stamp - run.scenario.start_time < 40.1
            or 70.0 <= m.stamp - run.scenario.start_time < 71.0
        )
    ]
    assert len(outlier_stamps) == 11
    refused = {d.stamp: d for d in estimator.ledger.decisions if not d.accepted and d.kind == "gps"}
    for stamp in outlier_stamps:
        assert refused[stamp].reason == GPS_OUTLIER
        assert "NIS" in refused[stamp].detail
    assert len(refused) == 11  # and no good fix was refused


def test_outliers_move_pose_less_than_3_sigma(clean_and_multipath):
    (_, clean), (_, dirty) = clean_and_multipath
    assert clean.local_frame.datum == dirty.local_frame.datum
    stamps = np.array([p.stamp for p in clean.filtered])
    poses = [p.pose for p in clean.filtered]
    for estimate_ in dirty.filtered:
        reference, _ = interpolate_poses(stamps, poses, np.array([estimate_.stamp]))
        sigma = np.sqrt(np.diag(estimate_.covariance[:3, :3]))
        assert np.all(np.abs(estimate_.position - reference[0]) < 3 * sigma), estimate_.stamp


def test_outage_coasts_and_reconverges():
    start, length = 45.0, 60.0
    run = simulate(scenario(gps=_gps(outages=[Outage(start=start, duration=length)])))
    estimator = estimate(run)
    t = np.array([p.stamp for p in estimator.filtered]) - run.scenario.start_time
    sigma = np.array([np.sqrt(p.covariance[0, 0] + p.covariance[1, 1]) for p in estimator.filtered])
    during = (t > start + 1) & (t < start + length)
    assert np.all(np.diff(sigma[during]) > 0), "covariance grows through the outage"
    before = sigma[t < start][-1]
    assert sigma[during][-1] > 3 * before
    after = t > start + length + 10
    assert sigma[after].max() < 1.5 * before, "and shrinks once fixes return"
    err = errors(estimator, run, smoothed=False)
    horizontal = np.linalg.norm(err.position[:, :2], axis=1)
    assert horizontal[during].max() > horizontal[t < start].max(), "it really coasted"
    assert horizontal[after].max() < 1.0, "re-converged within 10 s"
    assert estimator.status()["refusals"] == {}


@pytest.mark.slow  # 6 s: two full runs, one shuffled
def test_shuffled_within_lag_gives_same_trajectory():
    run = simulate(scenario(legs=scenario().legs[:3]))
    rng = np.random.default_rng(3)
    delay = rng.uniform(0.0, 0.9, len(run.measurements))  # lag is 1.0 s
    arrival = np.array([m.stamp for m in run.measurements]) + delay
    shuffled = [run.measurements[i] for i in np.argsort(arrival, kind="stable")]
    assert shuffled != run.measurements
    in_order = estimate(run)
    run.measurements = shuffled
    out_of_order = estimate(run)
    a, b = in_order.trajectory(), out_of_order.trajectory()
    assert len(a) == len(b)
    gaps = [
        np.linalg.norm(p.translation() - q.translation())
        for (_, p), (_, q) in zip(a, b, strict=True)
    ]
    assert max(gaps) < 0.01
    assert not [d for d in out_of_order.ledger.decisions if not d.accepted]
