"""GPS + IMU fusion on open water: accuracy of the smoothed and the real-time estimate."""

import numpy as np
import pytest

from tests.factories import errors, estimate, scenario, simulate, vessel

SIGMA = 1.0  # m, standard-grade GPS per horizontal axis


DOPPLER_SIGMA = 0.05  # m/s per axis, a dual-antenna receiver's velocity


@pytest.fixture(scope="module", params=["with_ahrs", "gps_course_heading", "dual_antenna"])
def open_water(request):
    """AHRS + GPS; GPS alone (heading from the course); a dual-antenna receiver (true heading
    and Doppler velocity, as NMEA HDT/THS and VTG) without an AHRS."""
    config = vessel().model_copy(deep=True)
    gps = {"rate": 10, "grade": "standard", "sigma_horizontal": SIGMA}
    if request.param == "dual_antenna":
        gps.update(heading_sigma_deg=0.3, velocity_sigma=DOPPLER_SIGMA)
    scn = scenario(gps=gps)
    if request.param != "with_ahrs":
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
    elif variant == "dual_antenna":
        assert heading.max_yaw_deg < 0.5
    else:
        assert heading.rms_yaw_deg < 2.0


def test_status_names_inputs(open_water):
    _, estimator, variant = open_water
    used = set(estimator.status()["inputs_used"])
    assert {"gps", "imu"} <= used
    assert ("attitude" in used) == (variant == "with_ahrs")
    assert ({"gps_heading", "gps_velocity"} <= used) == (variant == "dual_antenna")


def test_doppler_velocity_tightens_the_velocity(open_water):
    run, estimator, variant = open_water
    stamps = np.array([p.stamp for p in estimator.filtered])
    velocity = np.array([p.velocity for p in estimator.filtered])
    error = (velocity - run.truth_at(stamps).velocity)[:, :2]
    rms = float(np.sqrt(np.mean(np.sum(error**2, axis=1))))
    # Fixes differenced over 1 s at sigma 1 m give about 0.1 m/s; Doppler at 0.05 m/s is used
    # directly (the lever arm's rotation-induced velocity removed).
    assert rms < (1.2 * np.sqrt(2) * DOPPLER_SIGMA if variant == "dual_antenna" else 0.3)


def test_covariance_is_consistent(open_water):
    """Real-time errors are mostly within 3 sigma of the reported covariance (not overconfident)."""
    run, estimator, _ = open_water
    err = errors(estimator, run, smoothed=False).position
    sigma = np.array([np.sqrt(np.diag(p.covariance[:3, :3])) for p in estimator.filtered])
    inside = np.all(np.abs(err[:, :2]) < 3 * sigma[:, :2], axis=1)
    assert inside.mean() > 0.95
