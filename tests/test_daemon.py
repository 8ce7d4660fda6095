"""End-to-end: real daemon processes on loopback, fed by publishers, queried by clients."""

import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zenoh

from tests.daemon_harness import (
    PREFIX,
    PROBE,
    DaemonProcess,
    listen_diagnostics,
    process_running,
    wait_until,
)
from tests.factories import scenario, vessel
from transport.service.client import SlamClient
from transport.service.configfile import dump_toml
from transport.service.estimator_process import segment_paths
from transport.tools.replay import run_recording
from transport.tools.simulate import simulate
from transport.wire.recording import RECORDING_NAME, read_messages

pytestmark = [pytest.mark.slow, pytest.mark.processes]  # real daemon processes


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sim")
    simulate(scenario(legs=scenario().legs[:3]), vessel(), folder)
    path = folder / RECORDING_NAME
    return path, sum(1 for _ in read_messages(path))


def _trajectory(snapshot: dict) -> np.ndarray:
    return np.array(snapshot["trajectory"])


@pytest.fixture(scope="module")
def offline(recording) -> np.ndarray:
    """What `slam replay --no-flush` makes of the same messages."""
    estimator = run_recording(recording[0], vessel(), flush=False).estimator
    return np.array([[s, *p.translation()] for s, p in estimator.trajectory()])


def test_published_run_equals_offline_replay(tmp_path, recording, offline):
    path, count = recording
    with DaemonProcess(tmp_path / "data") as daemon, SlamClient([daemon.endpoint], PREFIX) as pub:
        poses = []
        subscription = daemon.client.subscribe_pose(poses.append)
        assert pub.publish_recording(path, speed=40.0) == count
        daemon.wait_received(count)
        snapshot = daemon.client.map(trajectory=True)
        pose = daemon.client.pose()
        wait_until(lambda: len(poses) > 5, 10, "pose publications")
        subscription.undeclare()
    live = _trajectory(snapshot)[:, :4]
    assert live.shape == offline.shape
    assert np.abs(live - offline).max() < 1e-6
    assert pose.propagated and pose.wgs84 is not None
    # Published poses are propagated with IMU past the newest keyframe and move forward in time.
    stamps = [p.stamp for p in poses]
    assert stamps == sorted(stamps) and any(p.propagated for p in poses)
    # The daemon's own recording holds exactly what it accepted, in order.
    recorded = sum(
        1 for f in (tmp_path / "data").glob("recording-*.jsonl") for _ in read_messages(f)
    )
    assert recorded == count


def _half_published(tmp_path, path, half: int) -> DaemonProcess:
    """A daemon that has taken in and processed the first `half` messages of the recording."""
    daemon = DaemonProcess(tmp_path / "data").start()
    with SlamClient([daemon.endpoint], PREFIX) as pub:
        pub.publish_recording(path, speed=40.0, stop=half)
    daemon.wait_received(half)
    return daemon


def test_kill_9_and_restart_loses_nothing(tmp_path, recording, offline):
    path, count = recording
    half = count // 2
    daemon = _half_published(tmp_path, path, half)
    estimator = daemon.estimator_pid()
    assert daemon.kill(signal.SIGKILL) == -signal.SIGKILL
    # The estimator process goes with it: a restart must not find one still running.
    wait_until(lambda: not process_running(estimator), 10, "the orphaned estimator to stop")
    daemon = DaemonProcess(tmp_path / "data", port=daemon.port).start()
    try:
        assert daemon.client.status()["daemon"]["recovered_messages"] == half
        with SlamClient([daemon.endpoint], PREFIX) as pub:
            pub.publish_recording(path, speed=40.0, start=half)
        daemon.wait_received(count - half)
        snapshot = daemon.client.map(trajectory=True)
    finally:
        daemon.kill(signal.SIGTERM)
    live = _trajectory(snapshot)[:, :4]
    assert live.shape == offline.shape
    assert np.abs(live[:, 1:] - offline[:, 1:]).max() < 1e-3


@pytest.mark.parametrize("fault", ["killed", "hung"])
def test_the_watchdog_restarts_a_dead_or_hung_estimator_and_nothing_is_lost(
    tmp_path, recording, offline, fault
):
    """The estimator process killed, or stopped (SIGSTOP: alive, silent) mid-mission: the daemon
    stays up, says so (status `degraded` and `stale`, an `estimator_restarted` diagnostic),
    restarts it from the recording, and ends where an uninterrupted run ends."""
    path, count = recording
    half = count // 2
    config = vessel()
    config = config.model_copy(
        update={"daemon": config.daemon.model_copy(update={"watchdog_timeout": 5.0})}
    )
    config_path = tmp_path / "watchdog.toml"
    config_path.write_text(dump_toml(config))
    daemon = DaemonProcess(tmp_path / "data", config=str(config_path)).start()
    try:
        with SlamClient([daemon.endpoint], PREFIX) as pub:
            diagnostics, subscription = listen_diagnostics(daemon, pub)
            probes = daemon.received()
            pub.publish_recording(path, speed=40.0, stop=half)
            daemon.wait_received(probes + half)
            signum = signal.SIGKILL if fault == "killed" else signal.SIGSTOP
            subprocess.run(["kill", f"-{signum.value}", str(daemon.estimator_pid())], check=True)
            pub.publish_recording(path, speed=40.0, start=half)
            restarted = lambda: daemon.client.status()["daemon"]["counts"].get(  # noqa: E731
                "estimator_restarts", 0
            )
            wait_until(lambda: restarted() >= 1, 30, "the estimator restarted")
            daemon.wait_received(probes + count, timeout=180)
            snapshot = daemon.client.map(trajectory=True, timeout=30)
            status = daemon.client.status()
            subscription.undeclare()
        assert daemon.process.poll() is None
    finally:
        daemon.kill(signal.SIGTERM)
    # At least once: on a loaded machine a slow stretch may also outlast the short timeout here.
    assert [d["reason"] for d in diagnostics].count("estimator_restarted") >= 1
    assert status["daemon"]["degraded"] is None and not status["estimator"]["stale"]
    live = _trajectory(snapshot)[:, :4]
    assert live.shape == offline.shape
    assert np.abs(live - offline).max() < 1e-6


def test_bad_payloads_are_diagnosed_and_change_nothing(tmp_path, recording):
    """Each refused with a diagnostic naming the field, and logged (as JSON lines here, with the
    same key, reason and field); the daemon keeps running and its map is unchanged."""
    path, count = recording
    daemon = DaemonProcess(tmp_path / "data", log_format="json")
    with daemon, SlamClient([daemon.endpoint], PREFIX) as pub:
        pub.publish_recording(path, speed=40.0, stop=count // 2)
        daemon.wait_received(count // 2)
        before = daemon.client.map(trajectory=True)
        diagnostics, subscription = listen_diagnostics(daemon, pub)
        gps = f"{PREFIX}/sensors/gps"
        probe = PROBE
        good = json.loads(
            next(m for _, m in read_messages(path) if m.schema_ == "asv.gps_fix/1").model_dump_json(
                by_alias=True
            )
        )
        bad = [
            (gps, b'{"schema": "asv.gps_fix/1", "stamp": 17', "message"),
            (gps, json.dumps({**good, "schema": "asv.gps_fix/9"}).encode(), "schema"),
            (gps, json.dumps({**good, "latitude_deg": 123.0}).encode(), "latitude_deg"),
            (gps, json.dumps({**good, "covariance": [[1, 0], [0, 1]]}).encode(), "covariance"),
            (f"{PREFIX}/sensors/imu", np.random.default_rng(1).bytes(1 << 20), "payload"),
        ]
        for key, payload, _ in bad:
            # BLOCK: a loaded link must not drop the megabyte (Zenoh's default drops).
            pub.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
        real = lambda: [d for d in diagnostics if d["key"] != probe]  # noqa: E731
        wait_until(lambda: len(real()) >= len(bad), 60, "diagnostics")
        after = daemon.client.map(trajectory=True)
        assert daemon.process.poll() is None
        subscription.undeclare()
    assert [d["field"] for d in real()] == [field for _, _, field in bad]
    assert all(d["reason"] == "invalid_message" and d["detail"] for d in real())
    assert after == before
    records = [json.loads(line) for line in daemon.log_path.read_text().splitlines() if line]
    logged = [(r["key"], r["field"]) for r in records if r.get("reason") == "invalid_message"]
    assert [(key, field) for key, _, field in bad] == [k for k in logged if k[0] != probe]


def test_third_party_zenoh_cli_reads_pose(tmp_path, recording):
    path, count = recording
    with DaemonProcess(tmp_path / "data") as daemon, SlamClient([daemon.endpoint], PREFIX) as pub:
        pub.publish_recording(path, speed=40.0, stop=count // 2)
        daemon.wait_received(count // 2)
        # The `zenoh` command of the zenoh-cli package (PyPI), installed beside this interpreter.
        zenoh_cli = shutil.which("zenoh", path=str(Path(sys.executable).parent))
        out = subprocess.run(
            [
                zenoh_cli,
                "--mode",
                "peer",
                "--connect",
                daemon.endpoint,
                "--cfg",
                "scouting/multicast/enabled:false",
                "get",
                "-s",
                f"{PREFIX}/slam/pose",
                "--decoder",
                "json",
            ],
            capture_output=True,
            text=True,
            timeout=60,
            check=True,
        ).stdout
    assert '"schema": "asv.pose/1"' in out or '"schema":"asv.pose/1"' in out
    assert "position" in out


def test_recording_rotates_and_recovery_reads_every_segment(tmp_path, recording):
    """Small segments (`daemon.rotate_bytes`): the recording is spread over many files, each
    ending on a whole line, and a restart replays all of them in order."""
    path, count = recording
    half = count // 2
    config = vessel()
    config = config.model_copy(
        update={"daemon": config.daemon.model_copy(update={"rotate_bytes": 64 * 1024})}
    )
    config_path = tmp_path / "small-segments.toml"
    config_path.write_text(dump_toml(config))
    daemon = DaemonProcess(tmp_path / "data", config=str(config_path)).start()
    with SlamClient([daemon.endpoint], PREFIX) as pub:
        pub.publish_recording(path, speed=40.0, stop=half)
    daemon.wait_received(half)
    before = daemon.client.map(trajectory=True)
    daemon.kill(signal.SIGTERM)
    segments = segment_paths(tmp_path / "data")
    assert len(segments) > 3
    assert all(s.read_bytes().endswith(b"\n") for s in segments)
    assert sum(1 for s in segments for _ in read_messages(s)) == half
    daemon = DaemonProcess(tmp_path / "data", config=str(config_path), port=daemon.port).start()
    try:
        assert daemon.client.status()["daemon"]["recovered_messages"] == half
        daemon.wait_received(0)
        after = daemon.client.map(trajectory=True)
    finally:
        daemon.kill(signal.SIGTERM)
    assert np.abs(_trajectory(after)[:, 1:4] - _trajectory(before)[:, 1:4]).max() < 1e-9
