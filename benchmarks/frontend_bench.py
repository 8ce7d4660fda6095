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

from frontends.docks import DockDetector, DockDetectorConfig
from frontends.sim.lidar import OS1_128, HarborScanner
from frontends.sim.simulator import Trajectory
from frontends.vessels import Box, CameraCalibration, DepthFusion, VesselDetectorConfig
from transport.service.configfile import load_vessel
from transport.tools.simulate import load_scenario

RESULTS = Path(__file__).resolve().parent / "results" / "frontends.md"
SIGMAS = (0.0, 0.2, 0.5, 1.0)
MATCH_RADIUS = 5.0  # m: a detection within this of a visible dock's centre detects it
FOOTPRINT_MARGIN = 1.0  # m: or a detection whose centre lies on its footprint grown by this
VISIBLE_POINTS = 30  # hits that make a dock "in view" for recall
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


def _in_footprint(world: np.ndarray, dock, margin: float = FOOTPRINT_MARGIN) -> bool:
    """Whether a point lies on the dock's footprint box (grown by `margin`), top view."""
    yaw = np.radians(dock.yaw_deg)
    offset = world[:2] - np.array(dock.position[:2])
    along = offset @ np.array([np.cos(yaw), np.sin(yaw)])
    across = offset @ np.array([-np.sin(yaw), np.cos(yaw)])
    return abs(along) <= dock.length / 2 + margin and abs(across) <= dock.width / 2 + margin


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


def precision_recall(sigma: float) -> dict:
    """Two matching rules: the detection's centre on the dock's footprint (grown by 1 m), the
    usual centre-in-box rule of LiDAR detection; and within 5 m of the dock's centre, which a
    partly seen 12-20 m dock often misses even when found."""
    scenario = load_scenario("thesis-three-docks")
    scanner = HarborScanner(scenario.objects, OS1_128)
    detector = DockDetector(DockDetectorConfig(noise_sigma=max(sigma, 0.05)))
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


def dock_latency(runs: int = 30) -> tuple[float, float, int]:
    scenario = load_scenario("thesis-three-docks")
    scanner = HarborScanner(scenario.objects, OS1_128)
    detector = DockDetector()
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


def report(rows: dict, dock: tuple, fusion: tuple) -> str:
    lines = [
        "# Front-end benchmark",
        "",
        "Command: `taskset -c 0 .venv/bin/python -m benchmarks.frontend_bench` (one core).",
        "",
        "## Dock detector vs LiDAR noise",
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
        "| sigma (m) | match | detection P / R | thesis detection P / R | classification "
        "accuracy | thesis classification P / R | centroid error (m) |",
        "|---|---|---|---|---|---|---|",
    ]
    for sigma, row in rows.items():
        (tp, tr), (cp, cr) = THESIS[sigma]
        for name in ("footprint", "radius"):
            r = row[name]
            lines.append(
                f"| {sigma:.1f} | {name} | {100 * r['precision']:.1f}% / "
                f"{100 * r['recall']:.1f}% | {tp:.1f}% / {tr:.1f}% | "
                f"{100 * r['class_accuracy']:.1f}% | {cp:.1f}% / {cr:.1f}% | "
                f"{r['centroid_error']:.2f} |"
            )
    lines += [
        "",
        f"Scans per noise level: {next(iter(rows.values()))['scans']}.",
        "",
        "## Per-frame latency (one core)",
        "",
        "| step | median ms | p95 ms | thesis (4.2.5) | goal |",
        "|---|---|---|---|---|",
        f"| dock detector, {dock[2]}-point OS1-128 scan | {dock[0]:.1f} | {dock[1]:.1f} | "
        "148.8 ms | < 50 ms |",
        f"| camera fusion step (131,072 points, 5 boxes; ONNX inference excluded) | "
        f"{fusion[0]:.1f} | {fusion[1]:.1f} | 216.7 ms (whole detector) | < 10 ms |",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    rows = {sigma: precision_recall(sigma) for sigma in SIGMAS}
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(report(rows, dock_latency(), fusion_latency()))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
