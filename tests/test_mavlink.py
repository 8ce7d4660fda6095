"""MAVLink without a link: the frames (NED/FRD against ENU/FLU), the autopilot's messages made
measurements and back, its time base, the pose and obstacles made ODOMETRY and
OBSTACLE_DISTANCE_3D, and a telemetry log imported and replayed."""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from frontends.sim.simulator import Simulator
from slam.errors import SlamError
from slam.measurements import Attitude, GpsFix, ImuSample
from tests.dataflash import write_bin
from tests.factories import scenario, vessel
from transport.mavlink.autopilot import boot_origin_of, encode, encoder, mission, write_tlog
from transport.mavlink.frames import enu_flu_from_ned_frd, ned_frd_from_enu_flu
from transport.mavlink.inbound import MavlinkInput
from transport.mavlink.outbound import obstacle_fields, obstacle_sectors, odometry_fields
from transport.tools.mavlink_import import import_mavlink_log
from transport.tools.replay import run_recording
from transport.wire.recording import write_measurements
from transport.wire.schema import PoseMsg


def _wire(mav, message):
    """`message` as the bytes on the wire, read back."""
    return mav.decode(bytearray(message.pack(mav)))


@pytest.fixture(scope="module")
def short_mission():
    """45 s of the test legs with the rates a companion link carries: IMU 50 Hz, AHRS 10 Hz,
    RTK GPS 5 Hz with its speed and course (DataFlash logs always carry them)."""
    legs = scenario().legs[:2]
    run = Simulator(
        scenario(
            legs=legs,
            imu={"rate": 50.0},
            attitude={"rate": 10.0},
            gps={"rate": 5.0, "grade": "rtk", "velocity_sigma": 0.05},
        ),
        vessel(),
    ).run()
    return run


def test_heading_north_level_is_the_same_attitude_in_both_conventions():
    # ENU yaw 90 deg (x forward pointing north) is NED yaw 0.
    enu = Rotation.from_euler("z", 90, degrees=True)
    ned = ned_frd_from_enu_flu(enu)
    assert np.allclose(ned.as_matrix(), np.eye(3), atol=1e-12)
    assert np.allclose(enu_flu_from_ned_frd(ned).as_matrix(), enu.as_matrix())
    # Pitched bow up 10 deg: a positive ENU/FLU pitch is negative about FLU y, positive in FRD.
    bow_up = Rotation.from_euler("ZY", [90, -10], degrees=True)
    assert np.isclose(ned_frd_from_enu_flu(bow_up).as_euler("ZYX", degrees=True)[1], 10.0)


def test_the_autopilots_messages_give_back_the_measurements(short_mission):
    measurements = short_mission.measurements
    mav, origin = encoder(), boot_origin_of(measurements)
    converter = MavlinkInput(vessel())
    got, want = [], []
    for _, message, measurement in mission(mav, measurements, origin):
        got += converter.feed(_wire(mav, message))
        if measurement is not None and message is not None:
            want.append(measurement)
    assert len(got) == len(want) and converter.counts["no_time_base"] == 0
    for a, b in zip(got, want, strict=True):
        assert type(a) is type(b) and a.frame_id == b.frame_id
        assert abs(a.stamp - b.stamp) < 1e-6
        if isinstance(b, ImuSample):  # float32 on the wire
            assert np.allclose(a.accel, b.accel, atol=1e-5) and np.allclose(
                a.gyro, b.gyro, atol=1e-6
            )
        elif isinstance(b, Attitude):
            angle = (
                Rotation.from_quat(a.quaternion_xyzw).inv() * Rotation.from_quat(b.quaternion_xyzw)
            ).magnitude()
            assert angle < 1e-6 and a.covariance is None
        elif isinstance(b, GpsFix):  # 1e-7 deg, mm
            assert (
                abs(a.latitude_deg - b.latitude_deg) <= 0.6e-7
                and abs(a.altitude_m - b.altitude_m) <= 6e-4
            )
            assert np.allclose(a.covariance, b.covariance, rtol=1e-3) and a.fix_type == b.fix_type


def test_boot_stamped_messages_wait_for_the_time_base():
    mav, converter = encoder(), MavlinkInput(vessel())
    sample = ImuSample(1.8e9 + 5.0, "imu_link", np.array([0, 0, 9.81]), np.zeros(3))
    message = _wire(mav, encode(mav, sample, 1.8e9))
    assert converter.feed(message) == [] and converter.counts["no_time_base"] == 1
    # TIMESYNC: our request, the autopilot's boot clock in its reply.
    clock = iter([100.0, 100.2])  # sent, replied: the middle is 100.1 on this host
    converter.clock = lambda: next(clock)
    tc1, ts1 = converter.timesync_request()
    assert tc1 == 0
    converter.feed(_wire(mav, mav.timesync_encode(int(5.0e9), ts1)))
    (imu,) = converter.feed(message)
    assert imu.stamp == pytest.approx(100.1, abs=1e-9)  # boot 5 s is 100.1 on this host
    assert np.allclose(imu.accel, [0, 0, 9.81], atol=1e-5)  # FRD's -9.81 on z made FLU's


def _pose(position, yaw_deg, velocity) -> PoseMsg:
    covariance = np.diag([0.04, 0.09, 0.25, 1e-4, 2e-4, 3e-4])
    q = Rotation.from_euler("z", yaw_deg, degrees=True).as_quat()
    return PoseMsg(
        stamp=1.8e9, position=position, quaternion_xyzw=q.tolist(), velocity=velocity,
        covariance=covariance.tolist(), keyframe=3, keyframe_stamp=1.8e9, propagated=False,
    )  # fmt: skip


def test_the_pose_becomes_odometry_in_ned_and_frd():
    # At 10 m east, 20 m north, 1 m up, heading north (ENU yaw 90), 2 m/s north.
    fields = odometry_fields(_pose([10.0, 20.0, 1.0], 90.0, [0.0, 2.0, 0.0]), 123_000, 1)
    assert (fields["x"], fields["y"], fields["z"]) == (20.0, 10.0, -1.0)
    assert np.allclose(fields["q"], [1, 0, 0, 0], atol=1e-12)  # NED yaw 0
    assert np.allclose([fields["vx"], fields["vy"], fields["vz"]], [2, 0, 0], atol=1e-12)
    triangle = fields["pose_covariance"]
    assert len(triangle) == 21 and triangle[0] == 0.09 and triangle[6] == 0.04  # north, east
    assert (fields["frame_id"], fields["child_frame_id"], fields["reset_counter"]) == (20, 12, 1)
    mav = encoder()  # and it packs as a MAVLink 2 ODOMETRY
    assert _wire(mav, mav.odometry_encode(**fields)).x == pytest.approx(20.0)


def test_obstacles_become_body_frd_offsets_nearest_first():
    pose = _pose([0.0, 0.0, 0.0], 90.0, [0.0, 0.0, 0.0])  # heading north
    entries = [
        {"id": 4, "position": [0.0, 30.0, 0.0]},  # 30 m ahead
        {"id": 7, "position": [10.0, 0.0, 0.5]},  # 10 m to starboard (east), 0.5 m up
        {"id": None, "mmsi": 244000004, "position": [0.0, 500.0, 0.0]},  # beyond reach
    ]
    fields = obstacle_fields(pose, entries, 5000, most=5, min_distance=0.5, max_distance=200.0)
    assert [f["obstacle_id"] for f in fields] == [7, 4]
    assert np.allclose([fields[0]["x"], fields[0]["y"], fields[0]["z"]], [0, 10, -0.5], atol=1e-9)
    assert np.allclose([fields[1]["x"], fields[1]["y"], fields[1]["z"]], [30, 0, 0], atol=1e-9)


def test_obstacles_fill_the_sectors_their_extent_covers():
    pose = _pose([0.0, 0.0, 0.0], 90.0, [0.0, 0.0, 0.0])  # heading north
    entries = [
        {"id": 4, "position": [0.0, 30.0, 0.0], "extent": [10.0, 2.0, 1.0]},  # dead ahead
        {"id": 7, "position": [10.0, 0.0, 0.0]},  # abeam to starboard: bearing 90
    ]
    fields = obstacle_sectors(pose, entries, 0, min_distance=0.5, max_distance=200.0)
    distances = fields["distances"]
    assert len(distances) == 72 and fields["increment_f"] == 5.0 and fields["frame"] == 12
    # Sector i is centred on 5i deg. 5 m of half-extent at 30 m spans atan(5/30) = 9.5 deg each
    # side of the bow: sectors 70-72 and 0-2, at 30 - 5 m.
    assert [distances[i] for i in (70, 71, 0, 1, 2)] == [2500] * 5
    assert distances[18] == 1000  # 90 deg / 5 deg
    assert distances[3] == distances[69] == distances[36] == 20001  # max + 1 cm: nothing there
    mav = encoder()
    assert list(_wire(mav, mav.obstacle_distance_encode(**fields)).distances) == distances


def test_a_telemetry_log_imports_and_replays_to_the_same_trajectory(short_mission, tmp_path):
    run = short_mission
    tlog = tmp_path / "mission.tlog"
    assert write_tlog(tlog, run.measurements, run.arrivals) > 1000
    recording = tmp_path / "from_tlog.jsonl"
    counts = import_mavlink_log(tlog, recording, vessel())
    assert counts["time_base"] == "system_time" and "no_time_base" not in counts
    direct = tmp_path / "direct.jsonl"
    write_measurements(direct, "nautilus", run.measurements)
    a = run_recording(recording, vessel()).estimator.trajectory()
    b = run_recording(direct, vessel()).estimator.trajectory()
    assert len(a) == len(b) > 20
    gaps = [
        np.linalg.norm(p.translation() - q.translation())
        for (_, p), (_, q) in zip(a, b, strict=True)
    ]
    assert max(gaps) < 0.01  # the wire's 1e-7 deg and float32 IMU cost well under 1 cm


def test_a_dataflash_log_imports_and_replays_to_the_same_trajectory(short_mission, tmp_path):
    run = short_mission
    log = tmp_path / "00000042.BIN"
    write_bin(log, run.measurements, boot_origin_of(run.measurements))
    recording = tmp_path / "from_bin.jsonl"
    counts = import_mavlink_log(log, recording, vessel())
    assert counts["time_base"] == "gps_time" and counts["written"] == len(run.measurements)
    direct = tmp_path / "direct.jsonl"
    write_measurements(direct, "nautilus", run.measurements)
    a = run_recording(recording, vessel()).estimator
    b = run_recording(direct, vessel()).estimator
    # Heights above sea level, attitude in centidegrees: compared where both keyframed.
    served = {round(t, 6): p.translation() for t, p in a.trajectory()}
    common = [(t, p.translation()) for t, p in b.trajectory() if round(t, 6) in served]
    assert len(common) > 0.8 * b.num_keyframes > 20
    gaps = [np.linalg.norm(served[round(t, 6)] - p) for t, p in common]
    assert max(gaps) < 0.02


def test_a_malformed_log_is_a_clear_error(tmp_path):
    torn = tmp_path / "torn.tlog"
    torn.write_bytes(bytes(range(256)) * 40)
    with pytest.raises(SlamError, match="no MAVLink message"):
        import_mavlink_log(torn, tmp_path / "out.jsonl", vessel())
    with pytest.raises(SlamError, match="not a MAVLink telemetry log"):
        import_mavlink_log(Path(tmp_path / "flight.csv"), tmp_path / "out.jsonl", vessel())
    (tmp_path / "empty.bin").write_bytes(b"\xa3\x95\x80" + bytes(86))
    with pytest.raises(SlamError, match="no GPS record"):
        import_mavlink_log(tmp_path / "empty.bin", tmp_path / "out.jsonl", vessel())
