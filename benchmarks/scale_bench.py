"""Scale benchmark, the query side of a large marina: an obstacles query's selection through the
map's KD-tree index beside the scan of every entry it replaced, and a map reply served from the
per-version cache beside building it, at 1,000 and 10,000 objects, in one process; and the
association's pre-filter over books of 100 to 10,000 landmarks.

Run: `taskset -c 0 .venv/bin/python -m benchmarks.scale_bench`. Writes
benchmarks/results/scale.md.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from slam.config import LandmarkConfig
from slam.landmarks import LandmarkBook, Observation
from transport.service.views import EntryIndex
from transport.wire import strict_json

RESULTS = Path(__file__).resolve().parent / "results" / "scale.md"
CLASSES = ("buoy", "vessel", "dock_t", "dock_straight")
SIDE = 2000.0  # m, the marina's extent
RADIUS = 200.0  # m, the autopilot's obstacles query


def _entries(count: int, rng) -> list[dict]:
    """Map entries as the daemon serves them (position, covariance, ellipse, class, ...)."""
    entries = []
    for n in range(count):
        covariance = np.diag(rng.uniform(0.05, 0.5, 3))
        entries.append(
            {
                "id": n,
                "class": CLASSES[n % len(CLASSES)],
                "state": "static",
                "position": [*rng.uniform(-SIDE / 2, SIDE / 2, 2), 0.3],
                "covariance": covariance.tolist(),
                "ellipse": {"sigmas": 3.0, "semi_major": 1.2, "semi_minor": 0.8, "angle_rad": 0.3},
                "observations": 40,
                "first_seen": 1.76e9,
                "last_seen": 1.76e9 + 600,
            }
        )
    return entries


def _scan(entries: list[dict], vessel: np.ndarray) -> list[dict]:
    """The selection before the index: every entry's distance, one at a time."""
    return [e for e in entries if np.linalg.norm(np.array(e["position"][:2]) - vessel) <= RADIUS]


def _ms(work, repeats: int) -> float:
    started = time.perf_counter()
    for _ in range(repeats):
        work()
    return (time.perf_counter() - started) * 1e3 / repeats


def row(count: int) -> dict:
    rng = np.random.default_rng(count)
    entries = _entries(count, rng)
    vessels = rng.uniform(-SIDE / 2, SIDE / 2, (50, 2))
    parameters = {"radius": str(RADIUS)}
    built = time.perf_counter()
    index = EntryIndex(entries)
    index_ms = (time.perf_counter() - built) * 1e3
    for vessel in vessels[:5]:  # the same selection either way
        assert index.select(parameters, vessel) == _scan(entries, vessel)
    scan = _ms(lambda: [_scan(entries, v) for v in vessels], 3) / len(vessels)
    indexed = _ms(lambda: [index.select(parameters, v) for v in vessels], 3) / len(vessels)
    returned = np.mean([len(index.select(parameters, v)) for v in vessels])
    cache = {("version",): strict_json.dumps({"landmarks": entries})}
    build = _ms(lambda: strict_json.dumps({"landmarks": entries}), 3)
    cached = _ms(lambda: cache[("version",)], 1000)
    return {
        "count": count,
        "returned": returned,
        "scan_ms": scan,
        "index_ms": indexed,
        "index_build_ms": index_ms,
        "reply_build_ms": build,
        "reply_cached_ms": cached,
    }


def prefilter_row(count: int, detections: int = 20) -> dict:
    """The association's pre-filter (`LandmarkBook._nearby`: landmarks last seen within
    `association_radius` of a frame's detections), numpy over every landmark, on a book of
    `count` landmarks spread over the marina."""
    book = LandmarkBook(LandmarkConfig())
    rng = np.random.default_rng(count)
    covariance = np.eye(3) * 0.25
    for position in rng.uniform(-SIDE / 2, SIDE / 2, (count, 3)):
        book.new_landmark(
            Observation(0.0, position, covariance, covariance, position, covariance, "buoy")
        )
    centre = rng.uniform(-SIDE / 4, SIDE / 4, 2)
    frame = [
        Observation(
            1.0, np.array([*xy, 0.0]), covariance, covariance, np.zeros(3), covariance, "buoy"
        )
        for xy in centre + rng.uniform(-100, 100, (detections, 2))
    ]
    assert [lm.id for lm in book._nearby(frame)] == [lm.id for lm in _gathered(book, frame)]
    return {
        "count": count,
        "candidates": len(book._nearby(frame)),
        "gathered_ms": _ms(lambda: _gathered(book, frame), 20),
        "prefilter_ms": _ms(lambda: book._nearby(frame), 20),
    }


def _gathered(book: LandmarkBook, frame: list) -> list:
    """The pre-filter before `LastSeen`: every landmark's last sighting gathered per frame, and
    a landmarks-by-detections distance matrix."""
    landmarks = list(book.landmarks.values())
    last = np.array([lm.history[-1].position[:2] for lm in landmarks])
    detections = np.array([o.position[:2] for o in frame])
    gaps = np.linalg.norm(last[:, None, :] - detections[None, :, :], axis=2)
    near = gaps.min(axis=1) <= book.config.association_radius
    return [lm for lm, keep in zip(landmarks, near, strict=True) if keep]


def report(rows: list[dict], prefilter: list[dict]) -> str:
    lines = [
        "# Scale: queries on a large map",
        "",
        "`taskset -c 0 .venv/bin/python -m benchmarks.scale_bench`: synthetic map entries as "
        f"the daemon serves them, spread over {SIDE / 1000:.0f} x {SIDE / 1000:.0f} km; 50 "
        f"vessel positions; the obstacles query's {RADIUS:.0f} m radius selection through the "
        "KD-tree index (`transport.service.views.EntryIndex`, built once per map version) "
        "beside the scan of every entry it replaced; the map reply (JSON of the entries) "
        "built, beside served from the per-version cache. Times in ms, one process.",
        "",
        "| objects | returned (mean) | radius selection, scan | radius selection, index "
        "| index build (once per version) | map reply, built | map reply, cached |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['count']:,} | {r['returned']:.0f} | {r['scan_ms']:.2f} | "
            f"{r['index_ms']:.3f} | {r['index_build_ms']:.2f} | {r['reply_build_ms']:.1f} | "
            f"{r['reply_cached_ms']:.4f} |"
        )
    lines += [
        "",
        "## The association's pre-filter",
        "",
        "A frame of 20 detections within 100 m of each other; `LandmarkBook._nearby` keeps the "
        "landmarks last seen within `association_radius` (25 m) of any: now from the "
        "last-sighting array the book keeps up as sightings come (`slam.landmarks.LastSeen`) "
        "and a KD-tree on the frame's detections, beside the way it was (every landmark's "
        "last sighting gathered per frame, a landmarks-by-detections distance matrix). The "
        "same candidates either way; only they go on to marginals.",
        "",
        "| landmarks | candidates kept | pre-filter, gathered (ms) | pre-filter, now (ms) |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {r['count']:,} | {r['candidates']} | {r['gathered_ms']:.2f} | {r['prefilter_ms']:.2f} |"
        for r in prefilter
    ]
    lines += [
        "",
        "Not here yet (issue #12): the estimator side of a 1,000-buoy field (association "
        "marginals deep in the Bayes tree, benchmarks/results/landmarks.md), a 24-hour patrol, "
        "and the daemon's load at 1,000 objects.",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    rows = [row(count) for count in (1000, 10000)]
    prefilter = [prefilter_row(count) for count in (100, 1000, 10000)]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(report(rows, prefilter))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
