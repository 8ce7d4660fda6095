"""The association's pre-filter keeps every landmark's last sighting in one array as sightings
come and go: it picks what a look at every landmark picks, through new landmarks, re-sightings,
merges, expiries and a whole book replaced (as the live map replaces its copy)."""

import numpy as np

from slam.config import LandmarkConfig
from slam.landmarks import STATIC, TENTATIVE, LandmarkBook, Observation

COVARIANCE = np.eye(3) * 0.25


def _observation(stamp: float, xy) -> Observation:
    position = np.array([*xy, 0.0])
    return Observation(stamp, position, COVARIANCE, COVARIANCE, position, COVARIANCE, "buoy")


def _looked_at_every_one(book: LandmarkBook, frame: list[Observation]) -> list[int]:
    radius = book.config.association_radius
    return [
        lm.id
        for lm in book.landmarks.values()
        if any(np.hypot(*(lm.history[-1].position[:2] - o.position[:2])) <= radius for o in frame)
    ]


def test_the_prefilter_follows_the_book_as_it_changes():
    rng = np.random.default_rng(11)
    book = LandmarkBook(LandmarkConfig())
    stamp = 0.0
    for step in range(600):
        stamp += 0.1
        action = rng.random()
        live = list(book.landmarks.values())
        if action < 0.45 or len(live) < 2:
            state = STATIC if rng.random() < 0.7 else TENTATIVE  # tentatives expire
            book.new_landmark(_observation(stamp, rng.uniform(-300, 300, 2)), state)
        elif action < 0.8:  # seen again, somewhere near where it was
            landmark = live[rng.integers(len(live))]
            book.record(landmark, _observation(stamp, landmark.history[-1].position[:2] + 5))
        elif action < 0.9:
            first, second = rng.choice(len(live), 2, replace=False)
            book.merge(live[first], live[second])
        else:
            book.expire(stamp + book.config.confirm_window * rng.random())
        if step == 300:  # a whole book put in its place, as the live map does
            book.landmarks = dict(book.landmarks)
        frame = [_observation(stamp, xy) for xy in rng.uniform(-300, 300, (8, 2))]
        assert [lm.id for lm in book.nearby(frame)] == _looked_at_every_one(book, frame)
    assert len(book.landmarks) > 50 and any(lm.state == TENTATIVE for lm in book.landmarks.values())
