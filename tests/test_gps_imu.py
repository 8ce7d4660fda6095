"""GPS + IMU fusion on open water: accuracy of the smoothed and the real-time estimate."""

import numpy as np
import pytest

from tests.factories import errors, estimate, scenario, simulate, vessel

SIGMA = 1.0  # m, standard-grade GPS per horizontal axis


@pytest.fixture(scope="module", params=["with_ahrs", "gps_course_heading"])
def open_water(request):
    config = vessel().model_copy(deep=True)
    scn = scenario(gps={"rate": 10, "grade": "standard", "sigma_horizontal": SIGMA})
    if request.param == "gps_course_heading":
        config.attitude.enabled = False
        scn = scn.model_copy(
            update={"attitude": scn.attitude.model_copy(update={"enabled": False})}
        )
    run = simulate(scn, config)
    return run, estimate(run, config), request.param


def test_smoothed_rmse_below_0_7_sigma(open_water):
    run, estimator, _ = open_water
    assert errors(estimator, run).horizontal_rmse < 0.7 * SIGMA


def test_real_time_rmse_below_sigma(open_water):
    run, estimator, _ = open_water
    assert errors(estimator, run, smoothed=False).horizontal_rmse < 1.0 * SIGMA


def test_heading_error_below_2_deg(open_water):
    """With the AHRS every keyframe's heading is within 2 deg. From GPS course alone heading is
    observable only while the vessel accelerates, so there the RMS over the run is what holds."""
    run, estimator, variant = open_water
    heading = errors(estimator, run)
    if variant == "with_ahrs":
        assert heading.max_yaw_deg < 2.0
    else:
        assert heading.rms_yaw_deg < 2.0


def test_status_names_inputs(open_water):
    _, estimator, variant = open_water
    used = set(estimator.status()["inputs_used"])
    assert {"gps", "imu"} <= used
    assert ("attitude" in used) == (variant == "with_ahrs")


def test_covariance_is_consistent(open_water):
    """Real-time errors are mostly within 3 sigma of the reported covariance (not overconfident)."""
    run, estimator, _ = open_water
    err = errors(estimator, run, smoothed=False).position
    sigma = np.array([np.sqrt(np.diag(p.covariance[:3, :3])) for p in estimator.filtered])
    inside = np.all(np.abs(err[:, :2]) < 3 * sigma[:, :2], axis=1)
    assert inside.mean() > 0.95
