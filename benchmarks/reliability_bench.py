"""Crash consistency: kill -9 of the daemon (and, separately, of its estimator process) at random
points while a recording is being published; the daemon restarted each time on the same data
folder (the estimator process is restarted by the daemon's watchdog); the publisher resumes from
what the daemon says it recovered. At the end the trajectory must equal an uninterrupted run's
within 1 mm, with 0 acknowledged (recorded) messages lost.

Run: `.venv/bin/python -m benchmarks.reliability_bench`. Writes benchmarks/results/reliability.md.
"""

from __future__ import annotations

import signal
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from tests.daemon_harness import PREFIX, DaemonProcess, process_running, wait_until
from tests.factories import scenario, vessel
from transport.service.client import SlamClient
from transport.service.configfile import dump_toml
from transport.service.estimator_process import segment_paths
from transport.tools.replay import run_recording
from transport.tools.simulate import simulate
from transport.wire.recording import RECORDING_NAME, read_messages

RESULTS = Path(__file__).parent / "results" / "reliability.md"
KILLS = 20


def harbor_recording(folder: Path) -> tuple[Path, int]:
    simulate(scenario(legs=scenario().legs[:3]), vessel(), folder)
    path = folder / RECORDING_NAME
    return path, sum(1 for _ in read_messages(path))


def _recorded(data_dir: Path) -> int:
    return sum(1 for segment in segment_paths(data_dir) for _ in read_messages(segment))


def _start(data_dir: Path, config: Path) -> tuple[DaemonProcess, float]:
    """A daemon up and recovered, and how long that took (s)."""
    started = time.monotonic()
    daemon = DaemonProcess(data_dir, config=str(config), ready_timeout=120).start()
    return daemon, time.monotonic() - started


def _watchdog_config(folder: Path) -> Path:
    config = vessel()
    # Checkpoints every second: most kills land between two, a few during one.
    daemon = config.daemon.model_copy(update={"watchdog_timeout": 3.0, "checkpoint_interval": 1.0})
    path = folder / "reliability.toml"
    path.write_text(dump_toml(config.model_copy(update={"daemon": daemon})))
    return path


def kill_daemon_runs(folder: Path, recording: Path, count: int, kills: int, seed: int) -> dict:
    """kill -9 of the daemon after each of `kills` random stretches of the publish."""
    rng = np.random.default_rng(seed)
    cuts = np.sort(rng.choice(np.arange(10, count - 10), kills, replace=False))
    data, config = folder / "daemon-kills", _watchdog_config(folder)
    recoveries, replayed, published, lost, position = [], [], [], 0, 0
    for cut in [*cuts, count]:
        daemon, recovery = _start(data, config)
        status = daemon.client.status()["daemon"]
        recovered = status["recovered_messages"]
        replayed.append(status["replayed_messages"])
        published.append(recovered)
        lost += max(0, _recorded(data) - recovered)  # recorded (acknowledged) but not recovered
        recoveries.append(recovery)
        position = recovered  # the publisher resumes from what the daemon has
        with SlamClient([daemon.endpoint], PREFIX) as publisher:
            publisher.publish_recording(recording, speed=0.0, start=position, stop=int(cut))
        if cut == count:
            daemon.wait_received(count - position, timeout=120)
            final = np.array(daemon.client.map(trajectory=True)["trajectory"])
            daemon.stop()
        else:
            estimator = daemon.estimator_pid()
            daemon.kill(signal.SIGKILL)  # mid-intake: some of the stretch is not yet recorded
            # A killed daemon takes its estimator process with it (it watches its parent).
            wait_until(lambda pid=estimator: not process_running(pid), 10, "the estimator to end")
    return {
        "final": final,
        "recoveries": recoveries,
        "replayed": replayed[1:],
        "published": published[1:],
        "lost": lost,
        "kills": kills,
    }  # the first start has nothing to recover


def kill_estimator_runs(folder: Path, recording: Path, count: int, kills: int, seed: int) -> dict:
    """kill -9 of the estimator process at `kills` random points; the daemon restarts it."""
    rng = np.random.default_rng(seed)
    cuts = np.sort(rng.choice(np.arange(10, count - 10), kills, replace=False))
    data, config = folder / "estimator-kills", _watchdog_config(folder)
    daemon, _ = _start(data, config)
    recoveries, replayed, published, position = [], [], [], 0
    with SlamClient([daemon.endpoint], PREFIX) as publisher:
        for number, cut in enumerate([*cuts, count]):
            publisher.publish_recording(recording, speed=0.0, start=position, stop=int(cut))
            position = int(cut)
            if cut == count:
                break
            killed = time.monotonic()
            subprocess.run(["kill", "-9", str(daemon.estimator_pid())], check=True)
            wait_until(
                lambda n=number: _restarts(daemon) > n and not _degraded(daemon),
                60,
                "the estimator restarted",
            )
            recoveries.append(time.monotonic() - killed)
            replayed.append(daemon.client.status()["daemon"]["replayed_messages"])
            published.append(position)
    daemon.wait_received(count, timeout=300)
    final = np.array(daemon.client.map(trajectory=True, timeout=30)["trajectory"])
    lost = count - daemon.client.status()["daemon"]["counts"].get("accepted", 0)
    daemon.stop()
    return {
        "final": final,
        "recoveries": recoveries,
        "replayed": replayed,
        "published": published,
        "lost": lost,
        "kills": kills,
    }


def _restarts(daemon: DaemonProcess) -> int:
    return daemon.client.status()["daemon"]["counts"].get("estimator_restarts", 0)


def _degraded(daemon: DaemonProcess) -> bool:
    return daemon.client.status()["daemon"]["degraded"] is not None


def difference_mm(final: np.ndarray, reference: np.ndarray) -> float:
    """Largest position difference (mm) between two trajectories of the same keyframes."""
    if final.shape[0] != reference.shape[0]:
        return float("inf")
    return float(np.abs(final[:, 1:4] - reference[:, 1:4]).max() * 1e3)


def reference_trajectory(recording: Path) -> np.ndarray:
    """The uninterrupted run: what the daemon holds after the whole publish (the lag unflushed)."""
    estimator = run_recording(recording, vessel(), flush=False).estimator
    return np.array([[s, *p.translation()] for s, p in estimator.trajectory()])


def report(count: int, runs: dict[str, dict], reference: np.ndarray) -> str:
    lines = [
        "# Reliability benchmark: crash consistency",
        "",
        "Command: `.venv/bin/python -m benchmarks.reliability_bench`. A simulated harbor "
        f"recording of {count} messages published as fast as the daemon takes it; kill -9 at "
        "random points (seeded); the daemon restarted on the same data folder after each "
        "(its estimator process restarted by the daemon's watchdog), the publisher resuming "
        "from the daemon's `recovered_messages`. Reference: the uninterrupted replay.",
        "",
        "| kill -9 of | kills | passed (final within 1 mm) | max difference mm | "
        "acknowledged lost | recovery p50 / max s | replayed after the checkpoint p50 / max |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, run in runs.items():
        difference = difference_mm(run["final"], reference)
        p50, top = np.percentile(run["recoveries"], [50, 100])
        replay_p50, replay_top = np.percentile(run["replayed"], [50, 100])
        lines.append(
            f"| {name} | {run['kills']} | {'yes' if difference < 1.0 else 'NO'} | "
            f"{difference:.6f} | {run['lost']} | {p50:.1f} / {top:.1f} | "
            f"{replay_p50:.0f} / {replay_top:.0f} of {count} |"
        )
    lines += [
        "",
        "Recovery: for the daemon, from the start of the new process to its liveliness token "
        "(Python start, the estimator process's start, the recording replayed); for the "
        "estimator process, from the kill to the daemon's status no longer degraded (the "
        "watchdog notices a dead process at its status rate, 1 Hz). The estimator process "
        "checkpoints itself every second here (`daemon.checkpoint_interval`, 30 s by default); "
        "a restart loads the newest checkpoint and replays only the messages recorded after it.",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    with tempfile.TemporaryDirectory() as directory:
        folder = Path(directory)
        recording, count = harbor_recording(folder / "sim")
        reference = reference_trajectory(recording)
        runs = {
            "the daemon": kill_daemon_runs(folder, recording, count, KILLS, seed=1),
            "the estimator process": kill_estimator_runs(folder, recording, count, KILLS, seed=2),
        }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(report(count, runs, reference))
    print(RESULTS.read_text())


if __name__ == "__main__":
    main()
