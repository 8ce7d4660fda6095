"""Front-end benchmark: dock detector precision/recall and centroid error at LiDAR noise
sigma = 0, 0.2, 0.5, 1.0 m beside the thesis's Tables 4.2-4.5; per-frame latency of the dock
detector on a full 131,072-point OS1-128 scan and of the camera detector's LiDAR fusion step,
beside the thesis's 148.8 ms and 216.7 ms (4.2.5).
Run: `taskset -c 0 .venv/bin/python -m benchmarks.frontend_bench`. Writes
benchmarks/results/frontends.md.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from frontends.dock_model import SHIPPED_MODEL
from frontends.docks import DockDetector, DockDetectorConfig
from frontends.sim.lidar import OS1_128, HarborScanner
from frontends.sim.scoring import score_map
from frontends.sim.simulator import Simulator, Trajectory
from frontends.train.docks_data import TEST_SEED
from frontends.train.docks_eval import (
    FOOTPRINT_MARGIN,
    RANGE_BINS,
    VISIBLE_POINTS,
    evaluate,
    in_box,
    merged,
    summary,
)
from frontends.vessels import Box, CameraCalibration, DepthFusion, VesselDetectorConfig
from slam.config import DOCK_CLASSES
from slam.estimator import Estimator
from slam.measurements import FeatureArray
from transport.service.configfile import load_vessel
from transport.tools.simulate import load_scenario

RESULTS = Path(__file__).resolve().parent / "results" / "frontends.md"
SIGMAS = (0.0, 0.2, 0.5, 1.0)
MATCH_RADIUS = 5.0  # m: a detection within this of a visible dock's centre detects it
THESIS = {  # Table 4.3 (detection) and 4.5 (classification), high-noise training, P / R %
    0.0: ((86.97, 85.96), (94.96, 94.75)),
    0.2: ((86.13, 85.19), (91.20, 91.19)),
    0.5: ((83.42, 81.75), (88.72, 88.71)),
    1.0: ((73.87, 71.03), (87.76, 87.63)),
}


def _poses(scenario, step: float = 2.0):
    trajectory = Trajectory(scenario)
    vessel = load_vessel(scenario.vessel)
    mount = vessel.vessel.frames["lidar"]
    mount_rotation = Rotation.from_quat(mount.rotation_xyzw).as_matrix()
    times = np.arange(5.0, scenario.duration, step)
    state = trajectory.state(times)
    for i in range(len(times)):
        yield (
            state.rotation[i] @ mount_rotation,
            state.position[i] + state.rotation[i] @ np.array(mount.translation),
            state.rotation[i],
        )


def _in_footprint(world: np.ndarray, dock) -> bool:
    """Whether a point lies on the dock's footprint box (grown by the margin), top view."""
    yaw = np.radians(dock.yaw_deg)
    return in_box(world, dock.position, yaw, dock.length, dock.width, FOOTPRINT_MARGIN)


def _match(detections: list, docks: list, matches) -> tuple[list, int]:
    """Greedy one-to-one matching; returns (matched (feature, dock index, gap) triples, false
    positives)."""
    found, fp = [], 0
    taken: set[int] = set()
    for feature, world in detections:
        gaps = [np.linalg.norm(world[:2] - np.array(o.position[:2])) for o in docks]
        candidates = [i for i in np.argsort(gaps) if i not in taken and matches(world, i, gaps)]
        if candidates:
            taken.add(int(candidates[0]))
            found.append((feature, int(candidates[0]), gaps[candidates[0]]))
        else:
            fp += 1
    return found, fp


DETECTORS = {"learned": str(SHIPPED_MODEL), "geometric": None}
HELD_OUT_SCENES = 600
HELD_OUT_GROUPS = {"0-0.2": (0.0, 0.2), "0.35-0.5": (0.35, 0.5), "0.75-1.0": (0.75, 1.0)}


def held_out(model: str | None) -> dict[tuple[str, str], dict]:
    """The detector on the held-out scenes of the training data's generator (seeds never
    trained on), by noise group, over all ranges and within the first range bin."""
    totals = evaluate(
        lambda sigma: DockDetector(DockDetectorConfig(noise_sigma=max(sigma, 0.05), model=model)),
        range(TEST_SEED, TEST_SEED + HELD_OUT_SCENES),
    )
    rows = {}
    for name, (low, high) in HELD_OUT_GROUPS.items():
        group = {key: t for key, t in totals.items() if low <= key[0] <= high}
        rows[name, "all"] = summary(merged(list(group.values())))
        near = [t for (_, where), t in group.items() if where == 0]
        rows[name, f"< {RANGE_BINS[0]:.0f} m"] = summary(merged(near))
    return rows


def precision_recall(sigma: float, model: str | None) -> dict:
    """Two matching rules: the detection's centre on the dock's footprint (grown by 1 m), the
    usual centre-in-box rule of LiDAR detection; and within 5 m of the dock's centre, which a
    partly seen 12-20 m dock often misses even when found."""
    scenario = load_scenario("thesis-three-docks")
    scanner = HarborScanner(scenario.objects, OS1_128)
    detector = DockDetector(DockDetectorConfig(noise_sigma=max(sigma, 0.05), model=model))
    rng = np.random.default_rng(int(sigma * 10) + 1)
    docks = scanner.objects
    rules = {
        "footprint": lambda world, i, gaps: _in_footprint(world, docks[i]),
        "radius": lambda world, i, gaps: gaps[i] < MATCH_RADIUS,
    }
    totals = {name: {"tp": 0, "fp": 0, "fn": 0, "correct": 0, "errors": []} for name in rules}
    for rotation, position, _ in _poses(scenario):
        points, labels = scanner.scan(rotation, position, sigma, rng)
        counts = np.bincount(labels[labels >= 0], minlength=len(docks))
        visible = {i for i, n in enumerate(counts) if n >= VISIBLE_POINTS}
        detections = [(f, position + rotation @ f.position) for f in detector.detect(points)]
        for name, rule in rules.items():
            found, fp = _match(detections, docks, rule)
            total = totals[name]
            total["tp"] += len(found)
            total["fp"] += fp
            total["fn"] += len(visible - {i for _, i, _ in found})
            total["correct"] += sum(f.object_class == docks[i].object_class for f, i, _ in found)
            total["errors"] += [gap for _, _, gap in found]
    result = {"scans": len(list(_poses(scenario)))}
    for name, total in totals.items():
        tp = total["tp"]
        result[name] = {
            "precision": tp / max(tp + total["fp"], 1),
            "recall": tp / max(tp + total["fn"], 1),
            "class_accuracy": total["correct"] / max(tp, 1),
            "centroid_error": float(np.mean(total["errors"] or [np.nan])),
        }
    return result


MAP_SCAN_STEP = 0.5  # s between the scans fed to the estimator


def docks_in_the_map(model: str | None, sigma: float = 0.2) -> dict:
    """`thesis-three-docks` with the dock detector run on ray-cast scans (every
    MAP_SCAN_STEP s, noise `sigma`, levelled with the true attitude) in place of the
    simulator's dock detections, fed with the rest of the simulated sensors to the estimator:
    the docks' map error and the landmarks that are no dock or one dock twice."""
    base = load_scenario("thesis-three-docks")
    detectors = {
        name: sim.model_copy(update={"enabled": False}) if name == "lidar_docks" else sim
        for name, sim in base.detectors.items()
    }
    scenario = base.model_copy(update={"detectors": detectors})
    vessel = load_vessel(scenario.vessel)
    run = Simulator(scenario, vessel).run()
    scanner = HarborScanner(scenario.objects, OS1_128)
    detector = DockDetector(DockDetectorConfig(noise_sigma=max(sigma, 0.05), model=model))
    rng = np.random.default_rng(7)
    arrays = []
    times = np.arange(5.0, scenario.duration, MAP_SCAN_STEP)
    for t, (rotation, position, _) in zip(times, _poses(scenario, MAP_SCAN_STEP), strict=False):
        points, _ = scanner.scan(rotation, position, sigma, rng)
        roll, pitch, _ = Rotation.from_matrix(rotation).as_euler("xyz")
        features = tuple(detector.detect(points, roll, pitch))
        arrays.append(FeatureArray(scenario.start_time + t, "lidar_docks", "lidar", features))
    estimator = Estimator(vessel)
    for measurement in sorted([*run.measurements, *arrays], key=lambda m: m.stamp):
        estimator.add(measurement)
    estimator.flush()
    score = score_map(estimator, run, min_observations=0)
    docks = {o.id: o.object_class for o in scenario.objects if o.object_class in DOCK_CLASSES}
    errors = [np.linalg.norm(score.errors[i][:2]) for i in docks if i in score.errors]
    landmarks = estimator.landmarks.landmarks
    classes = [
        landmarks[score.matched[i]].object_class == object_class
        for i, object_class in docks.items()
        if i in score.matched
    ]
    return {
        "found": len(errors),
        "classed": sum(classes),
        "docks": len(docks),
        "rmse": float(np.sqrt(np.mean(np.square(errors)))) if errors else float("nan"),
        "false": len(score.unmatched_landmarks),
        "duplicates": len(score.duplicates),
        "detections": sum(len(a.features) for a in arrays),
        "scans": len(arrays),
    }


def dock_latency(model: str | None, runs: int = 30) -> tuple[float, float, int]:
    scenario = load_scenario("thesis-three-docks")
    scanner = HarborScanner(scenario.objects, OS1_128)
    detector = DockDetector(DockDetectorConfig(model=model))
    rng = np.random.default_rng(0)
    rotation, position, _ = next(iter(_poses(scenario)))
    points, _ = scanner.scan(rotation, position, 0.05, rng)
    full = np.zeros((OS1_128.rings * OS1_128.azimuth_steps, 3))  # no-return beams are zeros
    full[: len(points)] = points
    times = []
    for _ in range(runs):
        started = time.perf_counter()
        detector.detect(full)
        times.append(time.perf_counter() - started)
    return float(np.median(times)) * 1e3, float(np.percentile(times, 95)) * 1e3, len(full)


def fusion_latency(runs: int = 50) -> tuple[float, float]:
    rng = np.random.default_rng(1)
    cloud = np.column_stack(
        [rng.uniform(1, 120, 131072), rng.uniform(-60, 60, 131072), rng.uniform(-3, 8, 131072)]
    )
    calibration = CameraCalibration()
    fusion = DepthFusion(calibration, VesselDetectorConfig())
    boxes = [Box("vessel", 0.9, 600 + 40 * i, 500, 700 + 40 * i, 560) for i in range(5)]
    times = []
    for _ in range(runs):
        started = time.perf_counter()
        fusion.fuse(boxes, cloud, 1.0, 0.9, lambda a, b: np.eye(4))
        times.append(time.perf_counter() - started)
    return float(np.median(times)) * 1e3, float(np.percentile(times, 95)) * 1e3


def report(held: dict, rows: dict, mapped: dict, latency: dict, fusion: tuple) -> str:
    lines = [
        "# Front-end benchmark",
        "",
        "Command: `taskset -c 0 .venv/bin/python -m benchmarks.frontend_bench` (one core).",
        "",
        "`learned`: the dock detector with the shipped model (frontends/models/docks.onnx, "
        "docs/frontends.md; `--learned`); `geometric`: the same clustering with the face "
        "rules and the visible box's centre (the default).",
        "",
        "## Docks on held-out simulated scenes",
        "",
        f"{HELD_OUT_SCENES} scenes of the training data's generator with seeds never trained "
        f"on (from {TEST_SEED}: other geometries, orientations, ranges, waves and noise; "
        "`frontends.train.docks_data`): one to four things around an OS1-128, docks (T, U, L, "
        "straight) and what is not a dock (vessels, breakwaters, sea walls, buoys, debris, a "
        "large ship's stern), scored by `frontends.train.docks_eval`: a dock is in view with "
        ">= 30 hits; a detection counts if its centre is on the dock's footprint grown by 1 m; "
        "a thing that is not a dock is rejected if no detection lands on its footprint (grown "
        "by 1 m). Class accuracy over the detections that found a dock. Centre error: to the "
        "footprint's centre. `range`: all, or only what lies within 40 m of the sensor (a "
        "dock, a false detection and a distractor each count at their own range). Goals "
        "(issue 15): P / R >= 90 / 90% at sigma <= 0.2 m and >= 80 / 80% at 1.0 m; class >= "
        "95% at <= 0.2 m, >= 90% at 1.0 m; centre median < 1 m at <= "
        "0.5 m; distractors rejected >= 95%.",
        "",
        "| sigma (m) | range | detector | docks in view | P / R | class accuracy | centre "
        "error median (m) | not docks rejected | ship sterns rejected |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key in next(iter(held.values())):
        for name, by_group in held.items():
            r = by_group[key]
            lines.append(
                f"| {key[0]} | {key[1]} | {name} | {r['docks']} | "
                f"{100 * r['precision']:.1f}% / "
                f"{100 * r['recall']:.1f}% | {100 * r['class_accuracy']:.1f}% | "
                f"{r['centre_median']:.2f} | {100 * r['rejected']:.1f}% | "
                f"{r['sterns'][0]} / {r['sterns'][1]} |"
            )
    lines += [
        "",
        "## Dock detector vs LiDAR noise: the thesis's three docks",
        "",
        "Synthetic OS1-128 scans (open3d ray casting) every 2 s along `thesis-three-docks` "
        "(T 12 x 8 m, U 14 x 10 m, straight 20 x 3 m, 1 m above water, the LiDAR about level "
        "with the decks), waves 0.15 m, Gaussian noise sigma on every point; the detector is "
        "told the noise level (as the thesis trained one network per level). A dock is in "
        f"view with >= {VISIBLE_POINTS} hits. Matching, one detection per dock: `footprint`, "
        f"the detection's centre on the dock's footprint grown by {FOOTPRINT_MARGIN:.0f} m "
        "(centre-in-box, as LiDAR detection is usually scored); `radius`, within "
        f"{MATCH_RADIUS:.0f} m of the dock's centre. Classification accuracy: the matched "
        "detections with the right type. Centroid error: to the footprint centre. Thesis: "
        "Tables 4.3 and 4.5, high-noise training.",
        "",
        "| sigma (m) | detector | match | detection P / R | thesis detection P / R | "
        "classification accuracy | thesis classification P / R | centroid error (m) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for sigma in SIGMAS:
        (tp, tr), (cp, cr) = THESIS[sigma]
        for detector, by_sigma in rows.items():
            for name in ("footprint", "radius"):
                r = by_sigma[sigma][name]
                lines.append(
                    f"| {sigma:.1f} | {detector} | {name} | {100 * r['precision']:.1f}% / "
                    f"{100 * r['recall']:.1f}% | {tp:.1f}% / {tr:.1f}% | "
                    f"{100 * r['class_accuracy']:.1f}% | {cp:.1f}% / {cr:.1f}% | "
                    f"{r['centroid_error']:.2f} |"
                )
    scans = next(iter(next(iter(rows.values())).values()))["scans"]
    lines += [
        "",
        f"Scans per noise level: {scans}.",
        "",
        "## Docks in the map from the detector",
        "",
        "`thesis-three-docks` with the simulator's own dock detections off: the dock detector "
        f"runs on ray-cast OS1-128 scans every {MAP_SCAN_STEP} s (noise sigma 0.2 m, levelled "
        "with the true attitude) and its features go with the simulated GPS, IMU, attitude and "
        "camera to the estimator. Map error: horizontal, of each dock's landmark matched "
        "within 3 sigma (benchmarks/results/landmarks.md has the same scenario with simulated "
        "detections). False: landmarks with no object within 3 sigma (a dock's landmark far "
        "from its centre counts here).",
        "",
        "| detector | docks mapped | their class right | map RMSE m | false / duplicate "
        "landmarks | features (scans) |",
        "|---|---|---|---|---|---|",
        *[
            f"| {name} | {m['found']} / {m['docks']} | {m['classed']} / {m['found']} "
            f"| {m['rmse']:.2f} | {m['false']} / "
            f"{m['duplicates']} | {m['detections']} ({m['scans']}) |"
            for name, m in mapped.items()
        ],
        "",
        "## Per-frame latency (one core)",
        "",
        "| step | median ms | p95 ms | thesis (4.2.5) | goal |",
        "|---|---|---|---|---|",
    ]
    for name, (median, p95, points) in latency.items():
        lines.append(
            f"| dock detector ({name}), {points}-point OS1-128 scan | {median:.1f} | "
            f"{p95:.1f} | 148.8 ms | < 50 ms |"
        )
    lines += [
        f"| camera fusion step (131,072 points, 5 boxes; ONNX inference excluded) | "
        f"{fusion[0]:.1f} | {fusion[1]:.1f} | 216.7 ms (whole detector) | < 10 ms |",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    held = {name: held_out(model) for name, model in DETECTORS.items()}
    rows = {
        name: {sigma: precision_recall(sigma, model) for sigma in SIGMAS}
        for name, model in DETECTORS.items()
    }
    mapped = {name: docks_in_the_map(model) for name, model in DETECTORS.items()}
    latency = {name: dock_latency(model) for name, model in DETECTORS.items()}
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(report(held, rows, mapped, latency, fusion_latency()))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
