"""Offline replay: a recording through the estimator (its one intake, in arrival order, as the
daemon's estimator process takes it), results to a folder."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import gtsam
import numpy as np

from slam.config import SlamConfig
from slam.errors import SlamError
from slam.estimator import Estimator
from slam.evaluation import interpolate_poses
from transport.service.configfile import dump_toml
from transport.service.quarantine import Quarantine
from transport.service.views import georeference, map_snapshot
from transport.wire import strict_json
from transport.wire.recording import read_messages
from transport.wire.schema import capture_stamp
from transport.wire.tum import write_tum

log = logging.getLogger(__name__)


@dataclass
class ReplayResult:
    estimator: Estimator
    summary: dict


def run_recording(recording: Path, config: SlamConfig, flush: bool = True) -> ReplayResult:
    """Replay `recording`. `flush=False` stops where a live daemon would be: the last `lag`
    seconds still buffered, as a daemon holds them until newer data arrives."""
    # Offline, the report lists every decision however long the recording.
    kept = config.estimator.model_copy(update={"history_kept": None})
    estimator = Estimator(config.model_copy(update={"estimator": kept}))
    quarantine = Quarantine(recording.parent)  # a daemon's data folder may hold one
    started = time.perf_counter()
    first, last = float("inf"), float("-inf")
    messages = 0
    for received, message in read_messages(recording):
        quarantine.feed(estimator, received, message)
        stamp = capture_stamp(message)
        first, last = min(first, stamp), max(last, stamp)
        messages += 1
    if flush:
        estimator.flush()
    if not estimator.initialized:
        raise SlamError(f"{recording}: the estimator never started ({estimator.startup.waiting})")
    wall = time.perf_counter() - started
    # Capture time, not receive time: a recording converted from a log has no real arrivals.
    span = max(last - first, 0.0) if messages else 0.0
    return ReplayResult(estimator, summarize(estimator, messages, span, wall))


def summarize(estimator: Estimator, messages: int, span: float, wall: float) -> dict:
    updates = np.array([t.update_seconds for t in estimator.timings]) * 1e3
    refusals = [
        {"stamp": d.stamp, "kind": d.kind, "reason": d.reason, "detail": d.detail}
        for d in estimator.ledger.decisions
        if not d.accepted
    ]
    frame = estimator.local_frame
    return {
        "final_pose": final_pose(estimator),
        "messages": messages,
        "keyframes": estimator.num_keyframes,
        "status": estimator.status(),
        "datum": None if frame is None else vars(frame.datum),
        "refusals": refusals,
        "timings": {
            "wall_seconds": wall,
            "recording_seconds": span,
            "speed_vs_real_time": span / wall if wall > 0 else None,
            "update_ms_p50": float(np.percentile(updates, 50)) if len(updates) else None,
            "update_ms_p99": float(np.percentile(updates, 99)) if len(updates) else None,
        },
    }


def trajectory_at_fixes(estimator: Estimator) -> list[tuple[float, gtsam.Pose3]]:
    """The smoothed trajectory at the capture stamp of every GPS fix the estimator used."""
    trajectory = estimator.trajectory()
    used = [d.stamp for d in estimator.ledger.decisions if d.kind == "gps" and d.accepted]
    if len(trajectory) < 2 or not used:
        return []
    stamps = np.array([stamp for stamp, _ in trajectory])
    query = np.array([s for s in used if stamps[0] <= s <= stamps[-1]])
    positions, rotations = interpolate_poses(stamps, [pose for _, pose in trajectory], query)
    return [
        (float(stamp), gtsam.Pose3(gtsam.Rot3(rotation.as_matrix()), position))
        for stamp, position, rotation in zip(query, positions, rotations, strict=True)
    ]


def final_pose(estimator: Estimator) -> dict | None:
    """The latest keyframe in map ENU, and (when georeferenced) in WGS84 and UTM."""
    latest = estimator.latest()
    if latest is None:
        return None
    return {
        "stamp": latest.stamp,
        "map": latest.position.tolist(),
        "yaw_rad": latest.yaw,
        "position_sigma_m": np.sqrt(np.diag(latest.covariance)[:3]).tolist(),
        **georeference(estimator, latest.position),
    }


def replay(
    recording: Path, config: SlamConfig, out_dir: Path, flush: bool = True, at_fixes: bool = False
) -> ReplayResult:
    """Run `recording`; write trajectory.tum, filtered.tum, map.json, summary.json, config.toml,
    and with `at_fixes` trajectory_at_fixes.tum: the smoothed trajectory at every used fix's
    stamp (between keyframes by interpolation), to compare with the fixes or a reference."""
    out_dir.mkdir(parents=True, exist_ok=True)
    result = run_recording(recording, config, flush)
    write_tum(out_dir / "trajectory.tum", result.estimator.trajectory())
    if at_fixes:
        write_tum(out_dir / "trajectory_at_fixes.tum", trajectory_at_fixes(result.estimator))
    write_tum(out_dir / "filtered.tum", result.estimator.filtered_trajectory())
    snapshot = map_snapshot(result.estimator, include_trajectory=True, include_graph=True)
    (out_dir / "map.json").write_text(strict_json.dumps(snapshot, indent=1))
    from transport.tools.render import render_map  # matplotlib, not loaded by the daemon

    render_map(snapshot, out_dir / "map", title=f"asv-slam: {recording.parent.name}")
    (out_dir / "summary.json").write_text(
        strict_json.dumps(result.summary, indent=2, default=float)
    )
    (out_dir / "config.toml").write_text(dump_toml(config))
    log.info("replayed %s: %d keyframes -> %s", recording, result.estimator.num_keyframes, out_dir)
    return result
