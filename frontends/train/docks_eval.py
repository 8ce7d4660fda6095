"""The dock detector, end to end, on held-out simulated scenes (frontends.train.docks_data):
detection precision and recall, classification accuracy, footprint centre error, and how often
what is not a dock (vessels, walls, buoys, debris, a ship's stern) is rejected.

A dock is in view with at least `VISIBLE_POINTS` hits. A detection finds the dock whose
footprint, grown by `FOOTPRINT_MARGIN`, holds its centre (one detection per dock, greedy by
distance); any other detection is a false positive. A thing that is not a dock is rejected when
no detection's centre lies on its footprint grown by the margin."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Iterable

import numpy as np

from frontends.docks import DockDetector, level_rotation
from frontends.train.docks_data import Thing, scan_scene

VISIBLE_POINTS = 30
FOOTPRINT_MARGIN = 1.0  # m
RANGE_BINS = (40.0, 80.0)  # m: the tallies split near / middle / far by the thing's range


def range_bin(point: np.ndarray) -> int:
    return int(np.searchsorted(RANGE_BINS, np.linalg.norm(point[:2])))


def on_footprint(point: np.ndarray, thing: Thing, margin: float = FOOTPRINT_MARGIN) -> bool:
    return in_box(point, thing.solid.position, thing.solid.yaw, thing.length, thing.width, margin)


def in_box(
    point: np.ndarray, center, yaw: float, length: float, width: float, margin: float
) -> bool:
    """Whether `point` lies on the footprint box (`center`, `yaw` rad, `length` along it and
    `width` across) grown by `margin`, top view."""
    offset = np.asarray(point[:2]) - np.asarray(center[:2])
    along = offset @ np.array([np.cos(yaw), np.sin(yaw)])
    across = offset @ np.array([-np.sin(yaw), np.cos(yaw)])
    return abs(along) <= length / 2 + margin and abs(across) <= width / 2 + margin


def evaluate(detector_for: Callable[[float], DockDetector], seeds: Iterable[int]) -> dict:
    """Per (noise sigma, range bin): tp, fp, fn, right class, centre errors, distractors seen /
    rejected (by kind), over the scenes of `seeds`; a dock, a false detection and a distractor
    count in their own range's bin. `detector_for(sigma)` gives the detector told that noise
    level."""
    totals: dict[tuple[float, int], dict] = defaultdict(
        lambda: {
            "tp": 0,
            "fp": 0,
            "fn": 0,
            "correct": 0,
            "errors": [],
            "seen": defaultdict(int),
            "rejected": defaultdict(int),
        }
    )
    detectors: dict[float, DockDetector] = {}
    for seed in seeds:
        scan = scan_scene(seed)
        if scan.sigma not in detectors:
            detectors[scan.sigma] = detector_for(scan.sigma)
        level = level_rotation(scan.roll, scan.pitch)
        found = detectors[scan.sigma].detect(scan.points, scan.roll, scan.pitch)
        centres = [level @ f.position for f in found]
        _tally(
            lambda where, sigma=scan.sigma: totals[sigma, range_bin(where)], scan, found, centres
        )
    return dict(totals)


def _tally(total_at: Callable, scan, found: list, centres: list) -> None:
    visible = scan.hits() >= VISIBLE_POINTS
    docks = [i for i, t in enumerate(scan.things) if t.is_dock]
    taken: set[int] = set()
    for feature, centre in sorted(
        zip(found, centres, strict=True), key=lambda fc: -fc[0].confidence
    ):
        candidates = [i for i in docks if i not in taken and on_footprint(centre, scan.things[i])]
        if not candidates:
            total_at(centre)["fp"] += 1
            continue
        best = min(
            candidates, key=lambda i: np.linalg.norm(centre[:2] - scan.things[i].solid.position[:2])
        )
        taken.add(best)
        thing = scan.things[best]
        total = total_at(thing.solid.position)
        total["tp"] += 1
        total["correct"] += feature.object_class == thing.kind
        total["errors"].append(float(np.linalg.norm(centre[:2] - thing.solid.position[:2])))
    for i in docks:
        if visible[i] and i not in taken:
            total_at(scan.things[i].solid.position)["fn"] += 1
    for i, thing in enumerate(scan.things):
        if thing.is_dock or not visible[i]:
            continue
        total = total_at(thing.solid.position)
        total["seen"][thing.kind] += 1
        total["rejected"][thing.kind] += not any(on_footprint(c, thing) for c in centres)


def merged(totals: list[dict]) -> dict:
    """One tally of several."""
    result = {"tp": 0, "fp": 0, "fn": 0, "correct": 0, "errors": []}
    result["seen"], result["rejected"] = defaultdict(int), defaultdict(int)
    for total in totals:
        for key in ("tp", "fp", "fn", "correct", "errors"):
            result[key] += total[key]
        for key in ("seen", "rejected"):
            for kind, count in total[key].items():
                result[key][kind] += count
    return result


def summary(total: dict) -> dict:
    tp = total["tp"]
    seen = sum(total["seen"].values())
    return {
        "precision": tp / max(tp + total["fp"], 1),
        "recall": tp / max(tp + total["fn"], 1),
        "class_accuracy": total["correct"] / max(tp, 1),
        "centre_median": float(np.median(total["errors"])) if total["errors"] else float("nan"),
        "rejected": sum(total["rejected"].values()) / max(seen, 1),
        "sterns": (total["rejected"]["ship_stern"], total["seen"]["ship_stern"]),
        "docks": tp + total["fn"],
    }
