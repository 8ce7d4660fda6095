"""IMU front-end: the documented CSV layout from a file, a serial port and as a process whose
recording, fused with the simulated GPS, gives the same trajectory as the simulator's own IMU."""

import subprocess
import sys
import threading

import numpy as np
import pytest

from frontends.imu import ImuCsvParser, ImuFormatError, run_imu
from frontends.sources import open_source
from slam.estimator import Estimator
from slam.measurements import Attitude, ImuSample
from tests.daemon_harness import PREFIX, DaemonProcess, run_cli, wait_until
from tests.factories import lagged_vessel_file, scenario, simulate, vessel
from transport.service.client import SlamClient
from transport.service.pacing import Pacer
from transport.wire.recording import read_messages
from transport.wire.schema import encode, from_measurement, key_for, to_measurements

pytestmark = pytest.mark.processes  # processes of its own, or real-time pacing


@pytest.fixture(scope="module")
def run():
    return simulate(scenario(legs=scenario().legs[:2]))


def _samples(run) -> list[ImuSample]:
    return [m for m in run.measurements if isinstance(m, ImuSample)]


def _csv(samples, quaternion=None) -> list[str]:
    """Rows in a column order of our choosing, named by the header (repr keeps every bit)."""
    lines = ["gx,gy,gz,stamp,ax,ay,az" + (",qx,qy,qz,qw" if quaternion is not None else "")]
    for s in samples:
        row = [*s.gyro, s.stamp, *s.accel] + ([] if quaternion is None else list(quaternion))
        lines.append(",".join(repr(float(v)) for v in row))
    return lines


def _parse(lines, **kwargs):
    parsed, attitudes = [], []
    parser = run_imu(iter(lines), parsed.extend, attitudes.append, ImuCsvParser(**kwargs))
    return parsed, attitudes, parser


def test_header_layout_and_bad_lines(run):
    samples = _samples(run)[:500]
    lines = _csv(samples)
    lines[10:10] = ["# a comment", "1.0,2.0", "a,b,c,d,e,f,g", "0,0,nan,1,0,0,9.8", ""]
    parsed, attitudes, parser = _parse(lines)
    assert parser.counts["bad_line"] == 3 and parser.counts["samples"] == 500
    assert not attitudes
    for got, want in zip(parsed, samples, strict=True):
        assert got.stamp == want.stamp
        assert np.array_equal(got.accel, want.accel) and np.array_equal(got.gyro, want.gyro)


def test_positional_rows_with_orientation_and_nanosecond_stamps():
    quaternion = [0.0, 0.0, np.sin(0.25), np.cos(0.25)]
    rows = [
        f"{1.7e9 + i / 400:.4f},0.1,0.0,9.81,0.0,0.0,0.01," + ",".join(map(str, quaternion))
        for i in range(400)
    ]
    parsed, attitudes, parser = _parse(rows, attitude_rate=50.0)
    assert len(parsed) == 400 and parser.counts["bad_line"] == 0
    # 400 Hz orientation decimated to the 50 Hz asked for.
    assert len(attitudes) == 50 and isinstance(attitudes[0], Attitude)
    assert np.allclose(attitudes[0].quaternion_xyzw, quaternion)
    nanoseconds = ["stamp_ns,ax,ay,az,gx,gy,gz", "1700000000123456789,0,0,9.81,0,0,0"]
    parsed, _, _ = _parse(nanoseconds)
    assert parsed[0].stamp == pytest.approx(1700000000.123456789, abs=1e-6)
    unit = rows[0].rsplit(",", 4)[0] + ",0,0,0.5,0.5"
    _, attitudes, parser = _parse([unit])
    assert not attitudes and parser.counts["bad_quaternion"] == 1
    with pytest.raises(ImuFormatError, match="lacks"):
        _parse(["time,ax,ay,az,gx,gy,gz"])


def test_serial_source(run, monkeypatch):
    """A serial IMU: the port is the one mock (the edge of hardware), pyserial's loop:// port
    holding what the device sent; device path, baud rate and URL forms are parsed."""
    import serial

    samples = _samples(run)[:200]
    data = "".join(line + "\r\n" for line in _csv(samples)).encode()
    opened = []
    loopback = serial.serial_for_url

    def fake_port(url, baudrate, timeout):
        opened.append((url, baudrate))
        port = loopback("loop://", timeout=timeout)
        # The device sends as the reader takes it (loop:// holds only a few kB).
        threading.Thread(target=port.write, args=(data,), daemon=True).start()
        return port

    monkeypatch.setattr(serial, "serial_for_url", fake_port)
    parsed, _, _ = _parse(open_source("serial:/dev/ttyUSB0:460800", timeout=0.2))
    assert [s.stamp for s in parsed] == [s.stamp for s in samples]
    again, _, _ = _parse(open_source("serial:socket://127.0.0.1:5555", timeout=0.2))
    assert [s.stamp for s in again] == [s.stamp for s in samples]
    assert opened == [("/dev/ttyUSB0", 460800), ("socket://127.0.0.1:5555", 9600)]


@pytest.mark.slow
def test_frontend_process_recording_equals_the_simulated_imu(tmp_path, run):
    path = tmp_path / "imu.csv"
    path.write_text("\n".join(_csv(_samples(run))) + "\n")
    out = run_cli("frontend", "imu", "--source", f"file:{path}", "--record", str(tmp_path / "r"))
    assert f'"samples": {len(_samples(run))}' in out
    messages = [m for _, m in read_messages(tmp_path / "r")]
    assert all(len(m.samples) <= 10 for m in messages)
    recorded = [s for m in messages for s in to_measurements(m)]
    others = [m for m in run.measurements if not isinstance(m, ImuSample)]
    merged = sorted(recorded + others, key=lambda m: m.stamp)
    results = []
    for measurements in (merged, sorted(run.measurements, key=lambda m: m.stamp)):
        estimator = Estimator(vessel())
        for measurement in measurements:
            estimator.add(measurement)
        estimator.flush()
        results.append(np.array([p.translation() for _, p in estimator.trajectory()]))
    assert results[0].shape == results[1].shape and len(results[0]) > 50
    assert np.abs(results[0] - results[1]).max() < 1e-9


def test_pacer_holds_messages_until_their_stamps_are_due():
    """A deterministic clock: at pace 2, a message stamped 3 s after the first is due 1.5 s
    after it was sent; one already late is not held."""
    now = [100.0]
    slept = []

    def sleep(seconds):
        slept.append(seconds)
        now[0] += seconds

    pacer = Pacer(2.0, clock=lambda: now[0], sleep=sleep)
    pacer.wait(50.0)
    now[0] += 0.5
    pacer.wait(53.0)
    assert slept == [pytest.approx(1.0)] and now[0] == pytest.approx(101.5)
    now[0] += 5.0
    pacer.wait(54.0)  # due at 102.0, now 106.5: at once
    assert len(slept) == 1
    Pacer(0.0, clock=lambda: 0.0, sleep=sleep).wait(1e9)  # 0: never waits
    assert len(slept) == 1


@pytest.mark.slow
def test_paced_imu_file_and_gps_feed_a_live_daemon(tmp_path, run):
    """The IMU front-end plays a CSV file at 3x its stamps' pace into a live daemon, while the
    GPS fixes and attitudes come from another client at the same pace: nothing is refused
    for being late, and the daemon's trajectory is the offline estimate of the same inputs.
    Two wall-clock pacers in two processes share 2 cores here: a 5 s lag (not the default 1 s)
    keeps a scheduling hiccup from making an input late."""
    pace = 3.0
    config, config_path = lagged_vessel_file(tmp_path, 5.0)
    samples = _samples(run)
    path = tmp_path / "imu.csv"
    path.write_text("\n".join(_csv(samples)) + "\n")
    others = [m for m in run.measurements if not isinstance(m, ImuSample)]
    with DaemonProcess(tmp_path / "data", config=str(config_path)) as daemon:
        command = ["frontend", "imu", "--source", f"file:{path}", "--pace", str(pace)]
        imu = subprocess.Popen(
            [sys.executable, "-m", "transport.cli", *command, "--connect", daemon.endpoint],
            stdout=subprocess.PIPE,
        )
        # The other sensors start with the IMU's first batch, on the same clock.
        wait_until(lambda: daemon.received() >= 1, 30, "the first IMU batch")
        pacer = Pacer(pace)
        pacer.wait(samples[9].stamp)  # that batch's newest sample, due now
        with SlamClient([daemon.endpoint], PREFIX) as publisher:
            publishers = {}
            for measurement in others:
                pacer.wait(measurement.stamp)
                message = from_measurement(measurement)
                key = key_for(message)
                if key not in publishers:
                    publishers[key] = publisher.input_publisher(key, message.schema_)
                publishers[key].put(encode(message))
        assert imu.wait(timeout=120) == 0
        batches = -(-len(samples) // 10)
        status = daemon.client.wait_caught_up(batches + len(others))
        snapshot = daemon.client.map(trajectory=True)
    assert status["estimator"]["refusals"] == {}
    estimator = Estimator(config)
    for measurement in sorted(run.measurements, key=lambda m: m.stamp):
        estimator.add(measurement)
    offline = np.array([[s, *p.translation()] for s, p in estimator.trajectory()])
    live = np.array(snapshot["trajectory"])[:, :4]
    assert live.shape == offline.shape and len(live) > 50
    assert np.abs(live - offline).max() < 1e-6
