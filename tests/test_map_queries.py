"""Map queries that scale: the obstacles' radius and class selection through a KD-tree picks
exactly what a scan of every entry picks, in the map's order."""

import numpy as np

from transport.service.views import EntryIndex

CLASSES = ("buoy", "vessel", "dock_t", "dock_straight", "unknown")


def _marina(count: int, rng) -> list[dict]:
    return [
        {"id": n, "class": CLASSES[n % len(CLASSES)], "position": [*rng.uniform(-500, 500, 2), 0.0]}
        for n in range(count)
    ]


def _scanned(entries, radius, classes, vessel) -> list[int]:
    """Every entry looked at: what the index must equal."""
    kept = []
    for entry in entries:
        near = radius is None or np.hypot(*(np.array(entry["position"][:2]) - vessel)) <= radius
        kind = (
            classes is None or entry["class"] in classes or entry["class"].split("_")[0] in classes
        )
        if near and kind:
            kept.append(entry["id"])
    return kept


def test_a_radius_and_class_selection_is_what_a_full_scan_selects():
    rng = np.random.default_rng(4)
    entries = _marina(1000, rng)
    index = EntryIndex(entries)
    for _ in range(200):
        vessel = rng.uniform(-600, 600, 2)
        radius = float(rng.choice([5.0, 50.0, 200.0, 2000.0]))
        classes = [None, {"dock"}, {"buoy", "vessel"}][rng.integers(3)]
        parameters = {"radius": str(radius)}
        if classes is not None:
            parameters["class"] = ",".join(sorted(classes))
        got = [e["id"] for e in index.select(parameters, vessel)]
        assert got == _scanned(entries, radius, classes, vessel)
    assert [e["id"] for e in index.select({}, None)] == list(range(1000))


def test_an_empty_map_selects_nothing():
    assert EntryIndex([]).select({"radius": "200"}, np.zeros(2)) == []
