"""The daemon under the sustained input load, this tree beside a baseline revision, one after the
other on the same day and input: what a change did to the daemon's CPU and latency, apart from
how fast the shared machine is that day.

The load is `benchmarks.daemon_bench.sustained_load` (IMU 500 Hz in batches of 10, GPS 20 Hz,
AHRS 50 Hz, camera 30 Hz and LiDAR 10 Hz frames of the three-docks harbor with a dozen buoys),
simulated once; the baseline's daemon runs the code of a git worktree of `--baseline`. Per run:
CPU of both processes (and of the Zenoh-facing one alone) over each half, the pushed latency of
a detection frame (publish -> its detections on `slam/map/changes`) per half, keyframes.

Run: `.venv/bin/python -m benchmarks.daemon_load_bench --baseline REV`. Writes
benchmarks/results/daemon_load.md.
"""

from __future__ import annotations

import argparse
import contextlib
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

from benchmarks.daemon_bench import sustained_load

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "daemon_load.md"


def _git(*arguments: str, check: bool = True) -> str:
    done = subprocess.run(
        ["git", "-C", str(ROOT), *arguments], check=check, capture_output=True, text=True
    )
    return done.stdout.strip()


@contextlib.contextmanager
def _checkout(revision: str, where: Path) -> Iterator[Path]:
    """A git worktree of `revision` at `where`, removed afterwards."""
    _git("worktree", "add", "--detach", str(where), revision)
    try:
        yield where
    finally:
        _git("worktree", "remove", "--force", str(where), check=False)


def _pushed(load: dict, half: int) -> str:
    p50, p99, seen = load["latency_halves"][half]["pushed"]
    return f"{p50:.1f} / {p99:.1f} ({seen})"


def _rows(labels: list[str], loads: list[dict]) -> list[str]:
    quantities = [
        ("daemon CPU, both processes, first half (pushed only)", "cpu_percent_push_only", "%"),
        ("the same, second half (map also polled every 5 ms)", "cpu_percent_polled", "%"),
        ("the Zenoh-facing process alone, whole run", "cpu_percent_zenoh_process", "%"),
    ]
    lines = [
        "| quantity | " + " | ".join(labels) + " |",
        "|---|" + "---|" * len(labels),
    ]
    for name, key, unit in quantities:
        lines.append(f"| {name} | " + " | ".join(f"{load[key]:.1f}{unit}" for load in loads) + " |")
    for half, name in ((0, "first"), (1, "second")):
        lines.append(
            f"| pushed p50 / p99 ms (frames seen), {name} half | "
            + " | ".join(_pushed(load, half) for load in loads)
            + " |"
        )
    lines.append(
        "| keyframes at end | " + " | ".join(str(load["keyframes"]) for load in loads) + " |"
    )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", required=True, help="git revision to compare with")
    parser.add_argument("--seconds", type=float, default=90.0)
    options = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        ours = sustained_load(folder / "this", options.seconds)
        (folder / "baseline").mkdir()
        (folder / "baseline" / "sim").symlink_to(folder / "this" / "sim")
        with _checkout(options.baseline, folder / "baseline-code") as code:
            baseline = sustained_load(folder / "baseline", options.seconds, code=code)
    head = _git("rev-parse", "--short", "HEAD")
    lines = [
        "# The daemon under the sustained load, beside a baseline",
        "",
        f"Command: `.venv/bin/python -m benchmarks.daemon_load_bench --baseline "
        f"{options.baseline}` ({options.seconds:.0f} s each; this tree first, then the "
        "baseline's code on the same simulated input). The daemon and its estimator process "
        "on core 0, the publisher and the autopilot on core 1 (benchmarks/daemon_bench.py).",
        "",
        *_rows([f"baseline {options.baseline}", f"this tree ({head})"], [baseline, ours]),
        "",
    ]
    RESULTS.write_text("\n".join(lines))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
