"""The test that calls an object moving. Its velocity fit weighs each sighting by its full
covariance (a far detection's error lies along its line of sight); a mapped object tested at
every sighting for ten minutes is never called moving on its noise, and one that casts off is,
within a second or a few."""

import numpy as np
import pytest
from scipy.stats import chi2

from slam.config import LandmarkConfig
from slam.landmarks import STATIC, LandmarkBook, Observation, fit_velocity

RATE = 15.0  # Hz: a camera's sightings
CAST_OFF = 60.0  # s: moored until then


def _line_of_sight_covariance(angle: float, along: float = 0.6, across: float = 0.15):
    """A detection's covariance some 50 m off: depth error four times the bearing's."""
    c, s = np.cos(angle), np.sin(angle)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return rotation @ np.diag([along**2, across**2, 0.1]) @ rotation.T


def _sighting(stamp: float, xy, covariance: np.ndarray) -> Observation:
    position = np.array([*xy, 0.0])
    return Observation(stamp, position, covariance, covariance, position, covariance, "vessel")


def _noisy(rng, covariance: np.ndarray, xy=(0.0, 0.0)) -> np.ndarray:
    return np.asarray(xy) + np.linalg.cholesky(covariance[:2, :2]) @ rng.normal(size=2)


def test_a_still_objects_fitted_velocity_is_significant_as_often_as_its_level_says():
    rng = np.random.default_rng(3)
    gate, called = chi2.ppf(0.99, 2), 0
    trials = 4000
    for _ in range(trials):
        covariance = _line_of_sight_covariance(rng.uniform(0, 2 * np.pi))
        history = [_sighting(k / RATE, _noisy(rng, covariance), covariance) for k in range(20)]
        velocity, velocity_covariance = fit_velocity(history)
        called += velocity @ np.linalg.solve(velocity_covariance, velocity) > gate
    # 1% at most (the fit's scatter inflation only makes it rarer); weighted by each
    # sighting's trace alone it was 2.4%, the depth noise read as motion along the sight line.
    assert called / trials < 0.015


def _moored_book(rng, covariance):
    book = LandmarkBook(LandmarkConfig())
    return book, book.new_landmark(_sighting(0.0, _noisy(rng, covariance), covariance), STATIC)


def test_a_moored_boat_watched_for_ten_minutes_is_never_called_moving():
    rng = np.random.default_rng(0)
    covariance = _line_of_sight_covariance(0.3)
    book, boat = _moored_book(rng, covariance)
    single_window, confirmed = 0, 0
    for k in range(1, int(600 * RATE)):
        book.record(boat, _sighting(k / RATE, _noisy(rng, covariance), covariance))
        single_window += book.is_moving(boat, movable=True)
        confirmed += book.motion_confirmed(boat, movable=True)
    assert single_window > 0, "one window's test alone is fooled now and then"
    assert confirmed == 0


@pytest.mark.parametrize(("speed", "within"), [(1.2, 1.0), (0.4, 4.0)])
def test_a_boat_that_casts_off_is_called_moving_soon_after(speed, within):
    covariance = _line_of_sight_covariance(0.3)
    for seed in range(10):
        rng = np.random.default_rng(seed)
        book, boat = _moored_book(rng, covariance)
        for k in range(1, int((CAST_OFF + within) * RATE) + 1):
            stamp = k / RATE
            moved = (0.0, speed * max(stamp - CAST_OFF, 0.0))
            book.record(boat, _sighting(stamp, _noisy(rng, covariance, moved), covariance))
            if book.motion_confirmed(boat, movable=True):
                break
        assert stamp > CAST_OFF, "not before it moved"
        assert stamp - CAST_OFF <= within, f"seed {seed}: still static {within} s after"
