"""`slam bridge mavlink` between a real daemon and a stand-in autopilot on a real MAVLink link
(UDP on 127.0.0.1): the autopilot's GPS, AHRS and IMU drive the daemon to the trajectory the
JSON path gives, and what the bridge sends back (ODOMETRY, OBSTACLE_DISTANCE_3D) says what the
pose and obstacles queries say."""

import dataclasses
import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from frontends.sim.simulator import Simulator
from slam.evaluation import reframe
from slam.geodesy import Datum, LocalFrame
from slam.measurements import Attitude, FeatureArray
from tests.daemon_harness import PREFIX, DaemonProcess, wait_until
from tests.factories import lagged_vessel_file, vessel
from transport.mavlink.autopilot import StandInAutopilot
from transport.mavlink.outbound import obstacle_fields, odometry_fields
from transport.service.session import free_port
from transport.tools.replay import run_recording
from transport.tools.simulate import load_scenario
from transport.wire.recording import write_measurements
from transport.wire.schema import PoseMsg, encode, from_measurement, key_for

# A daemon, a bridge and an autopilot, each its own process.
pytestmark = [pytest.mark.slow, pytest.mark.processes]


def _mission():
    """The first 70 s of the three-dock run at a companion link's rates: IMU 50 Hz (HIGHRES_IMU),
    AHRS 10 Hz (ATTITUDE_QUATERNION, which has no covariance: the config's, on both paths), RTK
    GPS 5 Hz (GPS_RAW_INT); the LiDAR's docks over Zenoh."""
    base = load_scenario("thesis-three-docks")
    changes = {
        "legs": base.legs[:2],
        "imu": base.imu.model_copy(update={"rate": 50.0}),
        "attitude": base.attitude.model_copy(update={"rate": 10.0}),
        "gps": base.gps.model_copy(update={"rate": 5.0}),
    }
    run = Simulator(base.model_copy(update=changes), vessel()).run()
    run.measurements = [
        dataclasses.replace(m, covariance=None) if isinstance(m, Attitude) else m
        for m in run.measurements
    ]
    return run


def test_an_autopilot_over_mavlink_drives_the_daemon_as_the_json_path_does(tmp_path):
    run = _mission()
    port = free_port()
    # The mission plays at 5x: the default 1 s lag would leave the bridge's path (MAVLink, then
    # Zenoh) 0.2 s of wall time behind the docks' direct one, less than a busy core stalls it.
    config, config_path = lagged_vessel_file(tmp_path, 5.0)
    with DaemonProcess(tmp_path / "daemon", config=str(config_path)) as daemon:
        bridge = subprocess.Popen(
            [sys.executable, "-m", "transport.cli", "bridge", "mavlink",
             "--connect", f"udp:127.0.0.1:{port}", "--daemon", daemon.endpoint, "--prefix", PREFIX],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        publishers: dict = {}

        def publish(measurement) -> None:  # what MAVLink does not carry: the docks, over Zenoh
            message = from_measurement(measurement)
            key = key_for(message)
            if key not in publishers:
                publishers[key] = daemon.client.input_publisher(key, message.schema_)
            publishers[key].put(encode(message))

        autopilot = StandInAutopilot(f"udpout:127.0.0.1:{port}", run.measurements, 5.0, publish)
        stop = threading.Event()
        streaming = threading.Thread(target=autopilot.run, args=(stop,), daemon=True)
        streaming.start()
        try:
            wait_until(lambda: autopilot.done.is_set() or not streaming.is_alive(), 120, "mission")
            assert autopilot.done.is_set(), "the stand-in autopilot stopped"
            status = daemon.client.wait_caught_up(len(run.measurements), timeout=60)
            assert status["estimator"]["refusals"] == {} or set(
                status["estimator"]["refusals"]
            ) <= {"not_initialized"}
            live = daemon.client.map(trajectory=True, timeout=30)
            pose = daemon.client.pose()
            obstacles = daemon.client.query("obstacles", "radius=200")
            queried = time.monotonic()

            def odometry_of_pose():
                for _, message in reversed(autopilot.received):
                    if message.get_type() == "ODOMETRY":
                        return message if abs(message.x - pose.position[1]) < 1e-4 else None
                return None

            odometry = wait_until(odometry_of_pose, 10, "ODOMETRY of the final pose")
            sweep = wait_until(lambda: _sweep_after(autopilot, queried), 10, "an obstacle sweep")
        finally:
            stop.set()
            streaming.join(5)
            autopilot.close()
            bridge.send_signal(signal.SIGINT)
            out, err = bridge.communicate(timeout=20)
        assert bridge.returncode == 0, err
        counts = json.loads(out)
        assert counts["published"] > 3000 and "unconvertible" not in counts

    # The JSON path: the same mission as a recording, replayed where the daemon stands.
    recording = tmp_path / "json.jsonl"
    write_measurements(recording, "nautilus", run.measurements)
    replay = run_recording(recording, config, flush=False).estimator
    replayed = replay.trajectory()
    # Each map starts at its own first fix (the wire's 1e-7 deg apart): compared in one frame,
    # at the keyframes both made (one GPS quantum can move a keyframe by a measurement).
    served = {round(row[0], 6): np.array(row[1:4]) for row in live["trajectory"]}
    common = [(stamp, pose) for stamp, pose in replayed if round(stamp, 6) in served]
    assert len(common) > 0.8 * len(replayed) > 50
    frame = LocalFrame(Datum(**live["datum"]))
    positions = reframe(
        np.array([served[round(t, 6)] for t, _ in common]), frame, replay.local_frame
    )
    gaps = np.linalg.norm(positions - np.array([p.translation() for _, p in common]), axis=1)
    assert gaps.max() < 0.01, f"largest gap {gaps.max():.4f} m"

    # ODOMETRY says what the pose query says, in NED/FRD.
    expected = odometry_fields(pose, odometry.time_usec, 0)
    for name in ("x", "y", "z", "vx", "vy", "vz"):
        assert getattr(odometry, name) == pytest.approx(expected[name], abs=1e-4), name
    assert np.allclose(odometry.q, expected["q"], atol=1e-5)
    assert np.allclose(odometry.pose_covariance, expected["pose_covariance"], rtol=1e-4, atol=1e-9)

    # OBSTACLE_DISTANCE_3D: the nearest obstacles of the query, in the body frame.
    final = PoseMsg.model_validate(pose.model_dump(by_alias=True))
    wanted = obstacle_fields(final, obstacles["obstacles"], 0, 20, 0.5, 200.0)
    assert wanted, "the docks are mapped"
    got = {m.obstacle_id: (m.x, m.y, m.z) for m in sweep}
    for fields in wanted:
        assert np.allclose(
            got[fields["obstacle_id"]], (fields["x"], fields["y"], fields["z"]), atol=0.05
        )
    assert any(isinstance(m, FeatureArray) for m in run.measurements)


def _sweep_after(autopilot: StandInAutopilot, queried: float):
    """The OBSTACLE_DISTANCE_3D messages of a sweep whose query began after ours (received a
    whole sweep period after it: the map no longer changes by then, all input processed)."""
    period = 1.0 / vessel().mavlink.obstacle_rate
    sweep = [
        m for at, m in autopilot.received
        if m.get_type() == "OBSTACLE_DISTANCE_3D" and at > queried + period
    ]  # fmt: skip
    if not sweep:
        return None
    newest = sweep[-1].time_boot_ms
    return [m for m in sweep if m.time_boot_ms == newest]
