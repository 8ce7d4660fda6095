"""Revisits decided together: sightings held back as ambiguous, matched jointly.

On a return after a long drive the vessel's drift can put every old landmark just outside its
gate: each sighting alone is near a mapped object and too far from it (`AMBIGUOUS`), and the
landmarks are mapped again beside themselves. Yet the sightings of a few seconds share one
error, the drift of the pose they were placed from. Tested together with that error as one
unknown (joint compatibility, Neira and Tardos 2001, over a window of frames with the dead
reckoning between them), a consistent constellation is recognised where no single sighting
could be, and a wrong one fails: the correction it needs disagrees between its sightings, or
is implausible under the pose's covariance. No I/O, no graph: horizontal positions only.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from slam.landmarks import Observation, relative_covariances

_MAX_HELD = 12  # sightings searched together: the search is exponential in the worst case
_MAX_NODES = 5_000  # beyond this a frame's search decides nothing (a dense, ambiguous field)
_FREE = 1e-6


@dataclass(frozen=True)
class MappedPoint:
    """A static landmark's horizontal position and marginal covariance (map, m, m^2)."""

    position: np.ndarray
    covariance: np.ndarray


@dataclass(frozen=True)
class Hypothesis:
    """Sightings paired with landmarks (index in the held list -> landmark id), and the joint
    test's statistic (2 degrees of freedom per pair)."""

    pairs: dict[int, int]
    statistic: float


class JointTest:
    """The joint NIS of sightings paired with landmarks, sharing one correction c = (dx, dy,
    dyaw) of the newest pose: each sighting moves by J c, J = [I, perp(sighting - vessel)]. The
    correction has the pose's covariance as its prior and is solved for (it is not a free
    parameter: an implausible drift costs what it is worth)."""

    def __init__(self, sightings: list[Observation], covariances: list[np.ndarray], pose_xyyaw):
        newest = sightings[-1]
        self.positions = np.array([o.position[:2] for o in sightings])
        levers = self.positions - newest.origin[:2]
        self.jacobians = np.zeros((len(sightings), 2, 3))
        self.jacobians[:, 0, 0] = self.jacobians[:, 1, 1] = 1.0
        self.jacobians[:, 0, 2], self.jacobians[:, 1, 2] = -levers[:, 1], levers[:, 0]
        self.covariances = covariances
        self.prior_information = np.linalg.inv(pose_xyyaw)

    def term(self, i: int, mapped: MappedPoint) -> tuple[np.ndarray, np.ndarray, float]:
        """Sighting i paired with `mapped`: its (J^T W J, J^T W r, r^T W r), W the inverse of the
        two covariances, r the offset."""
        residual = self.positions[i] - mapped.position
        weight = np.linalg.inv(self.covariances[i] + mapped.covariance)
        weighted = self.jacobians[i].T @ weight
        return (
            weighted @ self.jacobians[i],
            weighted @ residual,
            float(residual @ weight @ residual),
        )

    def statistics(self, sums: tuple[np.ndarray, np.ndarray, float]) -> tuple[float, float]:
        """(relative, joint) of pairs whose terms add up to `sums`: their NIS with the
        correction free (how well the sightings agree with each other: it only grows as pairs
        are added, so it bounds the search), and with the correction's prior (the test)."""
        information, gradient, total = sums
        # A whisper of the prior keeps one pair's heading determined.
        systems = np.stack([information + _FREE * self.prior_information, information])
        systems[1] += self.prior_information
        solved = np.linalg.solve(systems, np.stack([gradient, gradient])[..., None])[..., 0]
        relative, joint = total - solved @ gradient
        return float(relative), float(joint)


class RevisitHold:
    """The ambiguous sightings of the last `window` seconds, and the joint decision on them."""

    def __init__(
        self, window: float, min_sightings: int, probability: float, max_nodes: int = _MAX_NODES
    ) -> None:
        self.window = window
        self.max_nodes = max_nodes
        self.min_sightings = min_sightings
        self.probability = probability
        # The chi-square at `probability` for 2 per pair, by the number of pairs.
        self._limits = chi2.ppf(probability, 2 * np.arange(_MAX_HELD + 1))
        self.held: deque[tuple[Observation, tuple[int, ...]]] = deque(maxlen=_MAX_HELD)
        self.cut = False  # whether the last search ran out of its budget, and so decided nothing

    def decide(
        self,
        frame: list[tuple[Observation, tuple[int, ...]]],
        landmarks: dict[int, MappedPoint],
    ) -> dict[int, int]:
        """Hold this frame's ambiguous sightings (each with the static landmarks it may be);
        return, for those of them a jointly compatible hypothesis pairs, their index in
        `frame` -> landmark id. Held sightings serve as evidence only: their frames are past."""
        self.cut = False
        if not frame or self.window <= 0:
            return {}
        stamp = frame[0][0].stamp
        while self.held and stamp - self.held[0][0].stamp > self.window:
            self.held.popleft()
        self.held.extend(frame)
        now = frame[-1][0]
        kept, covariances = [], []
        relative = relative_covariances([o for o, _ in self.held], now)
        for (observation, candidates), covariance in zip(self.held, relative, strict=True):
            if covariance is not None and candidates:
                kept.append((observation, candidates))
                covariances.append(covariance[:2, :2])
        current = {id(o): k for k, (o, _) in enumerate(frame)}
        if len(kept) < self.min_sightings or not any(id(o) in current for o, _ in kept):
            return {}
        pose = now.pose_covariance[np.ix_([0, 1, 5], [0, 1, 5])]
        test = JointTest([o for o, _ in kept], covariances, pose)
        best = self._search(kept, test, landmarks)
        if best is None:
            return {}
        self.held.clear()
        return {
            current[id(kept[i][0])]: lid
            for i, lid in best.pairs.items()
            if id(kept[i][0]) in current
        }

    def _search(self, kept, test: JointTest, landmarks) -> Hypothesis | None:
        """Branch and bound over pairings (one landmark per frame at most): the most pairs
        whose joint NIS passes, then the lowest. Branches are cut where the sightings no longer
        agree with each other (the relative NIS, which adding pairs only raises); a drift's
        improbability, counted once, is judged on the whole hypothesis. Whether a constellation
        is convincing grows with its size: a drift 4 sigma off fails with three pairs and
        passes with six that agree."""
        best: list[Hypothesis | None] = [None]
        budget = [self.max_nodes]

        terms: dict[tuple[int, int], tuple] = {}

        def consider(pairs: dict[int, int], sums) -> None:
            if len(pairs) < self.min_sightings or len(set(pairs.values())) < 2:
                return  # one landmark cannot fix the heading
            _, joint = test.statistics(sums)
            if joint > self._limits[len(pairs)]:
                return
            current = best[0]
            if current is None or (len(pairs), -joint) > (len(current.pairs), -current.statistic):
                best[0] = Hypothesis(dict(pairs), joint)

        def visit(i: int, pairs: dict[int, int], sums) -> None:
            budget[0] -= 1
            if budget[0] < 0:
                return
            if i == len(kept):
                consider(pairs, sums)
                return
            observation, candidates = kept[i]
            same_frame = {pairs[k] for k in pairs if kept[k][0].stamp == observation.stamp}
            for landmark_id in candidates:
                if landmark_id in same_frame or landmark_id not in landmarks:
                    continue
                if (i, landmark_id) not in terms:
                    terms[i, landmark_id] = test.term(i, landmarks[landmark_id])
                information, gradient, total = terms[i, landmark_id]
                grown = (sums[0] + information, sums[1] + gradient, sums[2] + total)
                pairs[i] = landmark_id
                relative, joint = test.statistics(grown)
                # Both only grow with more pairs; the joint test's limit at most to its
                # value with every sighting left paired.
                if (
                    relative <= self._limits[len(pairs)]
                    and joint <= self._limits[len(pairs) + len(kept) - i - 1]
                ):
                    visit(i + 1, pairs, grown)
                del pairs[i]
            found = best[0]
            if found is None or len(pairs) + len(kept) - i - 1 >= len(found.pairs):
                visit(i + 1, pairs, sums)

        visit(0, {}, (np.zeros((3, 3)), np.zeros(3), 0.0))
        self.cut = budget[0] < 0
        return None if self.cut else best[0]
