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
from slam.landmarks import STATIC, LandmarkBook, Observation
from slam.live import MapSender, _slim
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
    """The association's pre-filter (`LandmarkBook.nearby`: landmarks last seen within
    `association_radius` of a frame's detections), numpy over every landmark, on a book of
    `count` landmarks spread over the marina."""
    rng = np.random.default_rng(count)
    book = _book(count, rng)
    covariance = np.eye(3) * 0.25
    centre = rng.uniform(-SIDE / 4, SIDE / 4, 2)
    frame = [
        Observation(
            1.0, np.array([*xy, 0.0]), covariance, covariance, np.zeros(3), covariance, "buoy"
        )
        for xy in centre + rng.uniform(-100, 100, (detections, 2))
    ]
    assert [lm.id for lm in book.nearby(frame)] == [lm.id for lm in _gathered(book, frame)]
    return {
        "count": count,
        "candidates": len(book.nearby(frame)),
        "gathered_ms": _ms(lambda: _gathered(book, frame), 20),
        "prefilter_ms": _ms(lambda: book.nearby(frame), 20),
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


class _Mapped:
    """What a map sender reads of an estimator: its book and its mapped dict, which an iSAM2
    update replaces (`FeatureSensor.mapped_landmarks`)."""

    def __init__(self, book: LandmarkBook) -> None:
        self.landmarks = book
        self.mapped = {lm.id: (lm.history[-1].position, np.eye(3) * 0.25) for lm in book.live()}
        self.serial = 0

    def mapped_landmarks(self) -> dict:
        return self.mapped

    def mapped_changes(self, since: int) -> tuple[int, None]:
        return self.serial, None  # every entry made again at each update

    def update(self, rng) -> None:
        """An update: every position moves a little (a few past the sender's 1 cm)."""
        self.serial += 1
        self.mapped = {
            lid: (position + rng.normal(0, 0.003, 3), covariance)
            for lid, (position, covariance) in self.mapped.items()
        }


def sender_row(count: int, frames: int = 200, per_frame: int = 5, per_update: int = 5) -> dict:
    """A map's changes per frame (`slam.live.MapSender.changes`, what the estimator process
    sends the daemon) on a map of `count` static landmarks: a frame observes `per_frame` of
    them, an update comes every `per_update` frames; beside the way it was (every landmark's
    signature and every mapped position compared at every frame)."""
    rng = np.random.default_rng(count)
    book = _book(count, rng)
    for landmark in book.live():
        book.set_state(landmark, STATIC)
    estimator, sender, scanned = _Mapped(book), MapSender(), _ScanningSender()
    sender.everything(estimator)
    scanned.changes(estimator)
    times = {"now": 0.0, "scanned": 0.0}
    covariance = np.eye(3) * 0.25
    for frame in range(frames):
        for lid in rng.choice(count, per_frame, replace=False):
            landmark = book.landmarks[int(lid)]
            position = landmark.history[-1].position
            seen = Observation(
                1.0 + frame, position, covariance, covariance, position, covariance, "buoy"
            )
            book.record(landmark, seen)
        if frame % per_update == 0:
            estimator.update(rng)
        started = time.perf_counter()
        now = sender.changes(estimator)
        times["now"] += time.perf_counter() - started
        started = time.perf_counter()
        before = scanned.changes(estimator)
        times["scanned"] += time.perf_counter() - started
        assert now.landmarks.keys() == before[0].keys() and now.mapped.keys() == before[1].keys()
    return {
        "count": count,
        "now_ms": times["now"] * 1e3 / frames,
        "scanned_ms": times["scanned"] * 1e3 / frames,
    }


class _ScanningSender(MapSender):
    """The sender before the book said what changed: every landmark's (state, class,
    observations) and every mapped entry compared at every frame."""

    def __init__(self) -> None:
        super().__init__()
        self._signatures: dict[int, tuple] = {}

    def changes(self, estimator) -> tuple[dict, dict]:
        changed = {}
        for lid, landmark in estimator.landmarks.landmarks.items():
            signature = (landmark.state, landmark.object_class, landmark.observations)
            if self._signatures.get(lid) != signature:
                changed[lid] = _slim(landmark)
                self._signatures[lid] = signature
        mapped = estimator.mapped_landmarks()
        moved = {lid: entry for lid, entry in mapped.items() if self._moved(lid, *entry)}
        return changed, moved


def _book(count: int, rng) -> LandmarkBook:
    book = LandmarkBook(LandmarkConfig())
    covariance = np.eye(3) * 0.25
    for position in rng.uniform(-SIDE / 2, SIDE / 2, (count, 3)):
        book.new_landmark(
            Observation(0.0, position, covariance, covariance, position, covariance, "buoy")
        )
    return book


def report(rows: list[dict], prefilter: list[dict], senders: list[dict]) -> str:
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
        "A frame of 20 detections within 100 m of each other; `LandmarkBook.nearby` keeps the "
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
        "## The map's changes",
        "",
        "The estimator process sends the daemon the map's changes (`slam.live.MapSender`) "
        "with every frame of detections. A synthetic map of static landmarks; each frame "
        "observes 5 of them, an iSAM2 update every 5 frames moves every position by a few "
        "mm (at random: some drift past the 1 cm the sender reports). Now: the book keeps "
        "the ids changed since the sender last took them, and positions are compared only "
        "when an update replaced the mapped dict; before: every landmark's signature and "
        "every mapped position compared at every frame. The same changes either way "
        "(asserted). Mean ms per frame over 200 frames.",
        "",
        "| landmarks | changes, every landmark compared (ms) | changes, now (ms) |",
        "|---|---|---|",
    ]
    lines += [f"| {r['count']:,} | {r['scanned_ms']:.2f} | {r['now_ms']:.2f} |" for r in senders]
    lines += [
        "",
        "The estimator on a 1,000-buoy field: benchmarks/results/marina.md; a 24-hour patrol "
        "with its checkpoints: benchmarks/results/patrol.md (and patrol.png); the daemon on the "
        "100- and 1,000-buoy fields: benchmarks/results/daemon_marina.md; landmarks revisited "
        "after 6 hours: benchmarks/results/revisit.md.",
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    rows = [row(count) for count in (1000, 10000)]
    prefilter = [prefilter_row(count) for count in (100, 1000, 10000)]
    senders = [sender_row(count) for count in (100, 1000, 10000)]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(report(rows, prefilter, senders))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
