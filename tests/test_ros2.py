"""ROS 2 driver messages over Zenoh (zenoh-bridge-ros2dds keys, plain CDR) as daemon inputs:
NavSatFix, Imu and Odometry decoded with rosbags' typestore, bad CDR diagnosed as bad JSON is."""

import dataclasses
from collections import Counter

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader
from rosbags.rosbag2 import StoragePlugin, Writer

from frontends.gps import run_gps
from frontends.sim.scenario import OdometrySim
from slam.errors import SlamError
from slam.estimator import Estimator
from slam.measurements import Attitude, FeatureArray, GpsFix, ImuSample, Odometry
from tests.daemon_harness import DaemonProcess, listen_diagnostics, wait_until
from tests.factories import harbor_with_landmarks, scenario, simulate, vessel, with_sensors
from tests.shared_data import shared_file
from transport.ros2.messages import (
    TYPES,
    bridge_key,
    decode,
    encode,
    key_of,
    rmw_zenoh_key,
    to_ros,
    typestore,
)
from transport.ros2.outputs import EVERY_OUTPUT, OUTPUT_TYPES, POSE_OUTPUTS
from transport.service.client import SlamClient
from transport.service.configfile import dump_toml
from transport.tools.bag_import import import_bag
from transport.tools.mcap_export import SCENE_TOPIC, export_mcap
from transport.tools.replay import run_recording
from transport.tools.simulate import load_scenario
from transport.view import legend
from transport.wire.recording import RecordingWriter, read_messages
from transport.wire.schema import SchemaError, from_measurement, to_measurements

pytestmark = pytest.mark.processes  # processes of its own, or real-time pacing

STAMP = 1_760_000_000


def _types():
    return typestore().types


def _header(seconds: float, frame: str):
    types = _types()
    time = types["builtin_interfaces/msg/Time"](
        sec=int(seconds), nanosec=round((seconds % 1) * 1e9)
    )
    return types["std_msgs/msg/Header"](stamp=time, frame_id=frame)


def navsatfix(seconds: float, frame="gps", covariance_type=2, altitude=12.5, status=0):
    types = _types()
    return types["sensor_msgs/msg/NavSatFix"](
        header=_header(seconds, frame),
        status=types["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
        latitude=59.9,
        longitude=10.7,
        altitude=altitude,
        position_covariance=np.array([0.04, 0.01, 0.0, 0.01, 0.09, 0.0, 0.0, 0.0, 0.25]),
        position_covariance_type=covariance_type,
    )


def imu(seconds: float, orientation_covariance=None):
    types = _types()
    vector, quaternion = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Quaternion"]
    covariance = np.diag([1e-4, 1e-4, 4e-4]).ravel()
    return types["sensor_msgs/msg/Imu"](
        header=_header(seconds, "imu"),
        orientation=quaternion(x=0.0, y=0.0, z=np.sin(0.25), w=np.cos(0.25)),
        orientation_covariance=covariance
        if orientation_covariance is None
        else orientation_covariance,
        angular_velocity=vector(x=0.01, y=0.0, z=0.1),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=vector(x=0.2, y=0.0, z=9.81),
        linear_acceleration_covariance=np.zeros(9),
    )


def odometry(seconds: float):
    types = _types()
    point, quaternion = types["geometry_msgs/msg/Point"], types["geometry_msgs/msg/Quaternion"]
    vector = types["geometry_msgs/msg/Vector3"]
    pose = types["geometry_msgs/msg/Pose"](
        position=point(x=1.0, y=2.0, z=0.0), orientation=quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    )
    twist = types["geometry_msgs/msg/Twist"](
        linear=vector(x=1.5, y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=0.05)
    )
    covariance = np.diag([0.01, 0.01, 0.01, 1e-4, 1e-4, 1e-3]).ravel()
    return types["nav_msgs/msg/Odometry"](
        header=_header(seconds, "odom"),
        child_frame_id="base_link",
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=covariance),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=covariance),
    )


def _measurements(ros, kind: str, frames=None):
    messages = decode(encode(ros, kind), kind, frames or {})
    return [m for message in messages for m in to_measurements(message)]


def test_navsatfix_its_covariance_types_and_frames():
    (fix,) = _measurements(navsatfix(STAMP + 0.25), "gps", {"gps": "gps_antenna"})
    assert isinstance(fix, GpsFix) and fix.frame_id == "gps_antenna"
    assert fix.stamp == pytest.approx(STAMP + 0.25, abs=1e-6)  # header.stamp: capture time
    assert (fix.latitude_deg, fix.longitude_deg, fix.altitude_m) == (59.9, 10.7, 12.5)
    np.testing.assert_allclose(fix.covariance, np.diag([0.04, 0.09, 0.25]))  # diagonal known
    (known,) = _measurements(navsatfix(STAMP, covariance_type=3), "gps")
    assert known.covariance[0, 1] == pytest.approx(0.01)  # known: taken whole
    (unknown,) = _measurements(navsatfix(STAMP, covariance_type=0), "gps")
    assert unknown.covariance is None  # unknown: the estimator's default, not zeros
    (no_altitude,) = _measurements(navsatfix(STAMP, altitude=float("nan")), "gps")
    assert no_altitude.altitude_m == 0.0 and no_altitude.covariance[2, 2] == 100.0
    (no_fix,) = _measurements(navsatfix(STAMP, status=-1), "gps")
    assert no_fix.fix_type == 0


def test_imu_orientation_is_an_attitude_when_its_covariance_says_so():
    sample, attitude = _measurements(imu(STAMP), "imu")
    assert isinstance(sample, ImuSample) and isinstance(attitude, Attitude)
    np.testing.assert_allclose(sample.accel, [0.2, 0.0, 9.81])
    np.testing.assert_allclose(attitude.quaternion_xyzw, [0, 0, np.sin(0.25), np.cos(0.25)])
    no_orientation = np.array([-1.0, *np.zeros(8)])
    assert [type(m) for m in _measurements(imu(STAMP, no_orientation), "imu")] == [ImuSample]


def test_odometry_pose_and_twist():
    (odom,) = _measurements(odometry(STAMP), "odometry")
    assert isinstance(odom, Odometry) and (odom.frame_id, odom.child_frame_id) == (
        "odom",
        "base_link",
    )
    np.testing.assert_allclose(odom.position, [1.0, 2.0, 0.0])
    np.testing.assert_allclose(odom.linear_velocity, [1.5, 0.0, 0.0])
    assert odom.pose_covariance[5, 5] == pytest.approx(1e-3)


def test_a_twist_is_odometry_of_its_frame():
    stamped = _types()["geometry_msgs/msg/TwistWithCovarianceStamped"](
        header=_header(STAMP, "dvl"), twist=odometry(STAMP).twist
    )
    (odom,) = _measurements(stamped, "twist", {"dvl": "base_link"})
    assert (odom.frame_id, odom.child_frame_id) == ("odom", "base_link")
    assert odom.position is None and odom.linear_velocity[0] == 1.5


def target_list(seconds: float):
    """A radar's two targets: a buoy at (40, 5) m with its pose, a vessel given by its box."""
    types = _types()
    point, quaternion = types["geometry_msgs/msg/Point"], types["geometry_msgs/msg/Quaternion"]
    vector, pose = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Pose"]
    level = quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
    covariance = np.diag([0.25, 0.25, 1.0, 0.0, 0.0, 0.0]).ravel()

    def detection(class_id, score, at, box_at, size, track):
        hypothesis = types["vision_msgs/msg/ObjectHypothesisWithPose"](
            hypothesis=types["vision_msgs/msg/ObjectHypothesis"](class_id=class_id, score=score),
            pose=types["geometry_msgs/msg/PoseWithCovariance"](
                pose=pose(position=point(*at), orientation=level), covariance=covariance
            ),
        )
        box = types["vision_msgs/msg/BoundingBox3D"](
            center=pose(position=point(*box_at), orientation=level), size=vector(*size)
        )
        return types["vision_msgs/msg/Detection3D"](
            header=_header(seconds, "radar"), results=[hypothesis], bbox=box, id=track
        )

    return types["vision_msgs/msg/Detection3DArray"](
        header=_header(seconds, "radar"),
        detections=[
            detection("buoy", 0.9, (40.0, 5.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), ""),
            detection("vessel", 0.7, (0.0, 0.0, 0.0), (80.0, -10.0, 1.0), (12.0, 4.0, 3.0), "t7"),
        ],
    )


def test_a_target_list_is_a_feature_array_of_its_detector():
    (array,) = _measurements(target_list(STAMP), "detections:radar")
    assert isinstance(array, FeatureArray) and (array.detector, array.frame_id) == (
        "radar",
        "radar",
    )
    buoy, vessel_target = array.features
    np.testing.assert_allclose(buoy.position, [40.0, 5.0, 0.0])
    np.testing.assert_allclose(np.diag(buoy.covariance), [0.25, 0.25, 1.0])
    assert buoy.track_id is None and buoy.extent is None
    np.testing.assert_allclose(vessel_target.position, [80.0, -10.0, 1.0])  # the box centre
    assert vessel_target.track_id == "t7" and vessel_target.object_class == "vessel"
    with pytest.raises(ValueError, match="detector 'sonar' is not among detectors"):
        ros = vessel().ros2.model_copy(update={"detections": {"/targets": "sonar"}})
        type(vessel()).model_validate({**vessel().model_dump(), "ros2": ros.model_dump()})


def test_bad_cdr_is_a_schema_error():
    with pytest.raises(SchemaError, match="not a CDR sensor_msgs/msg/NavSatFix"):
        decode(b"\x00\x01\x00\x00garbage", "gps", {})
    assert bridge_key("/imu/data") == "imu/data" and bridge_key("/fix", "/boat") == "boat/fix"


def test_rmw_zenoh_keys_carry_the_rep_2016_type_hash():
    """Checked against hashes published in ROS 2 sources: std_msgs/String in rmw_zenoh's design
    document, sensor_msgs/NavSatFix in the golden-hash checks of ROS 2 message packages."""
    string = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    assert typestore().hash_rihs01("std_msgs/msg/String") == string
    navsatfix_hash = "RIHS01_62223ab3fe210a15976021da7afddc9e200dc9ec75231c1b6a557fc598a65404"
    assert (
        rmw_zenoh_key("/fix", TYPES["gps"])
        == f"0/fix/sensor_msgs::msg::dds_::NavSatFix_/{navsatfix_hash}"
    )
    assert rmw_zenoh_key("/imu/data", TYPES["imu"], domain_id=3).startswith(
        "3/imu/data/sensor_msgs::msg::dds_::Imu_/RIHS01_"
    )


def _as_ros_carries_them(run):
    """A run's fixes, IMU samples and twists as a NavSatFix, an Imu and a
    TwistWithCovarianceStamped carry them (no satellite count, speed or course in a
    NavSatFix)."""
    kept = []
    for m in run.measurements:
        if isinstance(m, GpsFix):
            kept.append(dataclasses.replace(m, satellites=0, speed_mps=None, course_deg=None))
        elif isinstance(m, ImuSample | Odometry):
            kept.append(m)
    return kept


@pytest.mark.slow
@pytest.mark.parametrize("keys", ["bridge", "rmw_zenoh"])
def test_daemon_takes_ros2_topics_as_it_takes_json(tmp_path, keys):
    """A simulated run's NavSatFix on /fix, Imu on /imu/data and a DVL's twist on /dvl/twist,
    real CDR on the keys of zenoh-bridge-ros2dds or rmw_zenoh, into a live daemon: the
    trajectory of the same measurements as asv-slam JSON, to 1e-6 m; a payload that is no CDR
    is diagnosed."""
    config = with_sensors(vessel(), attitude=False, odometry=True)
    ros = config.ros2.model_copy(
        update={
            "keys": keys,
            "topics": {"/fix": "gps", "/imu/data": "imu", "/dvl/twist": "twist"},
            "frames": {"gps": "gps_antenna", "imu": "imu_link"},
        }
    )
    config = config.model_copy(update={"ros2": ros})
    with_dvl = scenario(legs=scenario().legs[:2], odometry=OdometrySim(enabled=True))
    measurements = _as_ros_carries_them(simulate(with_dvl))
    assert {type(m) for m in measurements} == {GpsFix, ImuSample, Odometry}
    as_json = tmp_path / "as_json.jsonl"
    with RecordingWriter(as_json, "nautilus") as writer:
        for m in measurements:
            writer.write(from_measurement(m), received=m.stamp)
    json_path = run_recording(as_json, config, flush=False).estimator
    keys_of = {kind: key_of(config, topic, TYPES[kind]) for topic, kind in ros.topics.items()}
    path = tmp_path / "ros2.toml"
    path.write_text(dump_toml(config))
    with (
        DaemonProcess(tmp_path / "data", config=str(path)).start() as daemon,
        SlamClient([daemon.endpoint], "asv/nautilus") as publisher,
    ):
        diagnostics, subscription = listen_diagnostics(daemon, publisher)
        block = zenoh.CongestionControl.BLOCK
        topics = {
            k: publisher.session.declare_publisher(key, congestion_control=block)
            for k, key in keys_of.items()
        }
        for m in measurements:
            kind = {GpsFix: "gps", ImuSample: "imu", Odometry: "twist"}[type(m)]
            type_name, message = to_ros(m)
            topics[kind].put(bytes(typestore().serialize_cdr(message, type_name)))
        daemon.wait_received(len(measurements), timeout=120)
        snapshot = daemon.client.map(trajectory=True)
        publisher.session.put(keys_of["gps"], b"\x00\x01\x00\x00garbage")
        wait_until(lambda: any(d["key"] == keys_of["gps"] for d in diagnostics), 10, "the bad CDR")
        (bad,) = [d for d in diagnostics if d["key"] == keys_of["gps"]]
        tokens = [str(r.ok.key_expr) for r in publisher.session.liveliness().get("@ros2_lv/**")]
        assert bad["reason"] == "invalid_message" and "not a CDR" in bad["detail"]
        subscription.undeclare()
    live = np.array(snapshot["trajectory"])[:, :4]
    offline = np.array([[s, *p.translation()] for s, p in json_path.trajectory()])
    assert live.shape == offline.shape and len(live) > 50
    assert np.abs(live - offline).max() < 1e-6
    if keys == "rmw_zenoh":  # its subscriptions, as `ros2 topic list` finds them
        (fix_token,) = [t for t in tokens if "/MS/" in t and "/%fix/" in t]
        assert fix_token.split("/")[-3:-1] == keys_of["gps"].split("/")[-2:]  # type, hash
    else:
        assert not tokens


def _bag_of(measurements, path, storage) -> None:
    """Fixes and IMU samples as a rosbag2 of NavSatFix and Imu (no orientation)."""
    with Writer(path, version=8, storage_plugin=storage) as writer:
        topics = {TYPES["gps"]: "/fix", TYPES["imu"]: "/imu"}
        channels = {
            name: writer.add_connection(topic, name, typestore=typestore())
            for name, topic in topics.items()
        }
        for measurement in measurements:
            ros = to_ros(measurement)
            if ros is not None:
                data = typestore().serialize_cdr(ros[1], ros[0])
                writer.write(channels[ros[0]], round(measurement.stamp * 1e9), data)


@pytest.mark.slow
@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP], ids=str)
def test_a_bag_imported_replays_as_its_measurements(tmp_path, storage):
    """`slam import` on a rosbag2 (sqlite3 or MCAP) of a simulated run's fixes and IMU samples,
    then `slam replay`: the estimate of the same measurements taken directly, to a millimetre."""
    run = simulate(scenario(legs=scenario().legs[:2]))
    config = with_sensors(vessel(), attitude=False)
    ros = config.ros2.model_copy(update={"topics": {"/fix": "gps", "/imu": "imu"}})
    config = config.model_copy(update={"ros2": ros})
    _bag_of(run.measurements, tmp_path / "bag", storage)
    counts = import_bag(tmp_path / "bag", tmp_path / "recording.jsonl", config)
    fixes = sum(isinstance(m, GpsFix) for m in run.measurements)
    assert counts["messages"]["/fix"] == fixes and not counts["topics_missing"]
    imported = run_recording(tmp_path / "recording.jsonl", config).estimator
    direct = Estimator(config)
    for m in _as_ros_carries_them(run):
        direct.add(m)
    direct.flush()
    ours = np.array([p.translation() for _, p in imported.trajectory()])
    theirs = np.array([p.translation() for _, p in direct.trajectory()])
    assert ours.shape == theirs.shape and len(ours) > 50
    assert np.abs(ours - theirs).max() < 1e-3


def test_a_bag_with_a_target_list_imports_it_as_the_detectors_features(tmp_path):
    config = vessel()
    ros = config.ros2.model_copy(
        update={"topics": {"/fix": "gps"}, "detections": {"/radar/targets": "lidar_docks"}}
    )
    config = config.model_copy(update={"ros2": ros})
    with Writer(tmp_path / "bag", version=8, storage_plugin=StoragePlugin.MCAP) as writer:
        channel = writer.add_connection(
            "/radar/targets", TYPES["detections"], typestore=typestore()
        )
        for k in range(3):
            data = encode(target_list(STAMP + k), "detections:lidar_docks")
            writer.write(channel, round((STAMP + k + 0.05) * 1e9), data)
    counts = import_bag(tmp_path / "bag", tmp_path / "recording.jsonl", config)
    assert counts == {"messages": {"/radar/targets": 3}, "topics_missing": ["/fix"]}
    imported = [(r, m) for r, m in read_messages(tmp_path / "recording.jsonl")]
    arrays = [to_measurements(m)[0] for _, m in imported]
    assert [a.stamp for a in arrays] == [STAMP, STAMP + 1, STAMP + 2]
    assert [r for r, _ in imported] == pytest.approx([STAMP + k + 0.05 for k in range(3)])
    assert all(isinstance(a, FeatureArray) and a.detector == "lidar_docks" for a in arrays)
    assert [f.object_class for f in arrays[0].features] == ["buoy", "vessel"]


def test_a_ros1_bag_imports_as_a_rosbag2_does(tmp_path):
    """`slam import` on a ROS 1 bag (rosbags' rosbag1 writer, Noetic definitions: the header
    has a seq) of a run's fixes: the same fixes as from a rosbag2 of them."""
    from rosbags.rosbag1 import Writer as Ros1Writer
    from rosbags.typesys import Stores, get_typestore

    noetic = get_typestore(Stores.ROS1_NOETIC)
    run = simulate(scenario(legs=scenario().legs[:1]))
    fixes = [m for m in _as_ros_carries_them(run) if isinstance(m, GpsFix)]
    with Ros1Writer(tmp_path / "run.bag") as writer:
        channel = writer.add_connection("/fix", TYPES["gps"], typestore=noetic)
        for seq, fix in enumerate(fixes):
            _, message = to_ros(fix)
            header = noetic.types["std_msgs/msg/Header"](
                seq=seq, stamp=message.header.stamp, frame_id=message.header.frame_id
            )
            ros1 = noetic.types[TYPES["gps"]](**{**vars(message), "header": header})
            data = noetic.serialize_ros1(ros1, TYPES["gps"])
            writer.write(channel, round(fix.stamp * 1e9), data)
    _bag_of(fixes, tmp_path / "bag2", StoragePlugin.MCAP)
    config = vessel().model_copy(
        update={"ros2": vessel().ros2.model_copy(update={"topics": {"/fix": "gps"}})}
    )
    counts = import_bag(tmp_path / "run.bag", tmp_path / "ros1.jsonl", config)
    assert counts == {"messages": {"/fix": len(fixes)}, "topics_missing": []}
    import_bag(tmp_path / "bag2", tmp_path / "ros2.jsonl", config)
    ros1 = [m for _, m in read_messages(tmp_path / "ros1.jsonl")]
    ros2 = [m for _, m in read_messages(tmp_path / "ros2.jsonl")]
    assert ros1 == ros2 and len(ros1) > 10


def test_import_of_what_is_no_bag_is_a_one_line_error(tmp_path):
    config = vessel().model_copy(
        update={"ros2": vessel().ros2.model_copy(update={"topics": {"/fix": "gps"}})}
    )
    with pytest.raises(SlamError, match="not a readable ROS bag"):
        import_bag(tmp_path / "missing", tmp_path / "out.jsonl", config)
    with pytest.raises(SlamError, match="no topics to import"):
        import_bag(tmp_path / "missing", tmp_path / "out.jsonl", vessel())


@pytest.mark.slow
@pytest.mark.parametrize("keys", ["bridge", "rmw_zenoh"])
def test_daemon_publishes_the_fused_pose_to_ros2(tmp_path, keys):
    """Odometry, PoseWithCovarianceStamped and NavSatFix at pose_rate on their topics' keys (with
    rmw_zenoh's 33-byte attachment under its convention), as ROS 2 tools decode them."""
    recording, count = harbor_with_landmarks(tmp_path / "sim")
    config = vessel()
    outputs = EVERY_OUTPUT
    config = config.model_copy(
        update={"ros2": config.ros2.model_copy(update={"keys": keys, "outputs": outputs})}
    )
    path = tmp_path / "outputs.toml"
    path.write_text(dump_toml(config))
    received: dict[str, list] = {kind: [] for kind in outputs.values()}
    with (
        DaemonProcess(tmp_path / "data", config=str(path)).start() as daemon,
        SlamClient([daemon.endpoint], "asv/nautilus") as client,
    ):
        subscribers = [
            client.session.declare_subscriber(
                key_of(config, topic, OUTPUT_TYPES[kind]),
                lambda sample, kind=kind: received[kind].append(sample),
            )
            for topic, kind in outputs.items()
        ]
        client.publish_recording(recording, speed=0.0)
        daemon.wait_received(count, timeout=120)
        # The pose outputs come at pose_rate; the markers only when the map changed, which a
        # recording played at once may do in fewer than three drawings.
        wait_until(
            lambda: all(len(received[kind]) >= 3 for kind in POSE_OUTPUTS) and received["markers"],
            30,
            "poses and markers",
        )
        pose = daemon.client.pose()
        daemon_map = daemon.client.map()
        wait_until(
            lambda: (
                received["markers"]
                and _marker_keyframes(received["markers"][-1]) == daemon_map["keyframes"]
            ),
            30,
            "markers of the final map",
        )
        tokens = [str(r.ok.key_expr) for r in client.session.liveliness().get("@ros2_lv/**")]
        for subscriber in subscribers:
            subscriber.undeclare()
    ts = typestore()
    odometry = ts.deserialize_cdr(
        received["odometry"][-1].payload.to_bytes(), OUTPUT_TYPES["odometry"]
    )
    assert (odometry.header.frame_id, odometry.child_frame_id) == ("map", "base_link")
    position = odometry.pose.pose.position
    assert np.linalg.norm(np.array([position.x, position.y]) - np.array(pose.position[:2])) < 5.0
    assert np.all(np.linalg.eigvalsh(odometry.pose.covariance.reshape(6, 6)) > 0)
    stamped = ts.deserialize_cdr(received["pose"][-1].payload.to_bytes(), OUTPUT_TYPES["pose"])
    assert stamped.header.frame_id == "map"
    fix = ts.deserialize_cdr(received["fix"][-1].payload.to_bytes(), OUTPUT_TYPES["fix"])
    assert fix.latitude == pytest.approx(pose.wgs84["latitude_deg"], abs=1e-4)
    _assert_tf_composes_to_the_odometry(received["tf"], received["odometry"])
    _assert_markers_show_the_map(received["markers"][-1], daemon_map)
    if keys == "rmw_zenoh":
        # The daemon as a ROS 2 node with its publishers, as `ros2 topic list` finds them.
        assert any("/NN/%/%/asv_slam" in token for token in tokens)
        (odom_token,) = [t for t in tokens if "/MP/" in t and "%asv%odom/" in t]
        hash_ = typestore().hash_rihs01(OUTPUT_TYPES["odometry"])
        assert odom_token.endswith(f"/nav_msgs::msg::dds_::Odometry_/{hash_}/::,10:,:,:,,")
        attachments = [s.attachment.to_bytes() for s in received["odometry"]]
        assert all(len(a) == 33 and a[16] == 16 for a in attachments)
        sequences = [int.from_bytes(a[:8], "little") for a in attachments]
        assert sequences == sorted(sequences) and sequences[0] >= 1
    else:
        assert received["odometry"][-1].attachment is None


def _assert_tf_composes_to_the_odometry(tf_samples, odometry_samples) -> None:
    """map -> odom -> base_link lands where an Odometry message of the same stamp says (a
    stamp can have several: the pose at the newest input moves as the estimator catches up)."""
    ts = typestore()
    odometry: dict[tuple, list] = {}
    for sample in odometry_samples:
        message = ts.deserialize_cdr(sample.payload.to_bytes(), OUTPUT_TYPES["odometry"])
        position = message.pose.pose.position
        stamp = (message.header.stamp.sec, message.header.stamp.nanosec)
        odometry.setdefault(stamp, []).append([position.x, position.y, position.z])
    matched = 0
    for sample in tf_samples:
        map_odom, odom_base = ts.deserialize_cdr(
            sample.payload.to_bytes(), OUTPUT_TYPES["tf"]
        ).transforms
        assert (map_odom.header.frame_id, map_odom.child_frame_id) == ("map", "odom")
        assert (odom_base.header.frame_id, odom_base.child_frame_id) == ("odom", "base_link")
        stamp = (odom_base.header.stamp.sec, odom_base.header.stamp.nanosec)
        if stamp in odometry:
            matched += 1
            composed = np.array(
                [
                    getattr(map_odom.transform.translation, axis)
                    + getattr(odom_base.transform.translation, axis)
                    for axis in "xyz"
                ]
            )
            gaps = np.linalg.norm(np.array(odometry[stamp]) - composed, axis=1)
            assert gaps.min() < 1e-9
    assert matched >= 3


def _markers(sample):
    return typestore().deserialize_cdr(sample.payload.to_bytes(), OUTPUT_TYPES["markers"])


def _marker_keyframes(sample) -> int:
    edges = [m for m in _markers(sample).markers if m.ns == "odometry_edges"]
    return len(edges[0].points) if edges else 0


def _assert_markers_show_the_map(sample, snapshot) -> None:
    markers = _markers(sample)
    assert markers.markers[0].action == 3  # DELETEALL: removed landmarks leave the view
    by_ns: dict[str, list] = {}
    for marker in markers.markers[1:]:
        by_ns.setdefault(marker.ns, []).append(marker)
    spheres = by_ns.get("static_landmarks", []) + by_ns.get("moving_landmarks", [])
    assert sorted(m.id for m in spheres) == sorted(lm["id"] for lm in snapshot["landmarks"])
    assert len(by_ns["covariance"]) == len(by_ns["labels"]) == len(spheres)
    assert 0 < len(by_ns["odometry_nodes"][0].points) <= 6 * 500
    assert spheres and by_ns["odometry-static_edges"]
    # The thesis's scheme: type and colour of each kind (transport.ros2.markers).
    for marker in spheres:
        static = marker.ns == "static_landmarks"
        wanted = legend.TURQUOISE if static else legend.PURPLE
        assert marker.type == 2 and _rgba(marker) == wanted
        entry = next(lm for lm in snapshot["landmarks"] if lm["id"] == marker.id)
        where = [marker.pose.position.x, marker.pose.position.y, marker.pose.position.z]
        # The graph's estimate (the estimator process's) beside the live map's: the same
        # landmark to iSAM2's wildfire threshold.
        assert where == pytest.approx(entry["position"], abs=0.01)
    (orange,) = by_ns["odometry-static_edges"]
    assert orange.type == 5 and _rgba(orange) == legend.ORANGE
    assert by_ns["odometry_edges"][0].type == 4
    assert _rgba(by_ns["odometry_edges"][0]) == legend.YELLOW
    assert {m.type for m in by_ns["covariance"]} == {3} and {m.type for m in by_ns["labels"]} == {9}


def _rgba(marker):
    return pytest.approx((marker.color.r, marker.color.g, marker.color.b, marker.color.a))


@pytest.mark.slow
def test_export_writes_an_mcap_with_schemas_foxglove_reads(tmp_path):
    """`slam export`: ROS 2 channels with ros2msg schemas and CDR messages (what Foxglove
    opens), read back with the MCAP reference reader: inputs, poses, path, map, diagnostics."""
    run = simulate(load_scenario("thesis-manual-L"))
    recording = tmp_path / "recording.jsonl"
    with RecordingWriter(recording, "nautilus") as writer:
        for measurement in run.measurements:
            writer.write(from_measurement(measurement), received=measurement.stamp)
    counts = export_mcap(recording, tmp_path / "run.mcap", vessel())
    estimator = run_recording(recording, vessel()).estimator
    with (tmp_path / "run.mcap").open("rb") as file:
        reader = make_reader(file)
        summary = reader.get_summary()
        schemas = {
            channel.topic: summary.schemas[channel.schema_id]
            for channel in summary.channels.values()
        }
        scene = schemas.pop(SCENE_TOPIC)
        assert (scene.name, scene.encoding) == ("foxglove.SceneUpdate", "protobuf")
        assert all(s.encoding == "ros2msg" and s.data for s in schemas.values())
        encodings = {c.topic: c.message_encoding for c in summary.channels.values()}
        assert encodings.pop(SCENE_TOPIC) == "protobuf" and set(encodings.values()) == {"cdr"}
        last, read = {}, Counter()
        for schema, channel, message in reader.iter_messages():
            if channel.topic != SCENE_TOPIC:  # every ROS message decodes with its schema's type
                typestore().deserialize_cdr(message.data, schema.name)
            last[channel.topic] = message.data
            read[channel.topic] += 1
    assert read == counts
    assert counts["/slam/pose"] == estimator.num_keyframes and counts["/gps/fix"] > 100
    ts = typestore()
    path = ts.deserialize_cdr(last["/slam/path"], "nav_msgs/msg/Path")
    assert len(path.poses) == estimator.num_keyframes
    markers = ts.deserialize_cdr(last["/slam/map"], "visualization_msgs/msg/MarkerArray").markers
    spheres = {m.id: m for m in markers if m.ns in ("static_landmarks", "moving_landmarks")}
    mapped = estimator.mapped_landmarks()
    assert mapped and set(mapped) <= set(spheres)
    for landmark, (position, _) in mapped.items():
        shown = spheres[landmark].pose.position
        # iSAM2's estimate, to its wildfire threshold: the export asked for the full one first
        assert np.allclose([shown.x, shown.y, shown.z], position, atol=0.01)


def test_a_real_receivers_fixes_through_a_bag(tmp_path):
    """The u-blox F9P's NMEA log (real, ../shared) parsed, written as a rosbag2 of NavSatFix
    and imported: the same fixes (stamps to the ns, positions, covariances), and a GPS-only
    replay of them starts on the first."""
    lines = shared_file("nmea/ublox-zed-f9p-nmea.log").read_text().splitlines()
    fixes = []
    run_gps(iter(lines), fixes.append)
    _bag_of(fixes, tmp_path / "bag", StoragePlugin.MCAP)
    config = with_sensors(vessel(), imu=False, attitude=False)
    config = config.model_copy(
        update={"ros2": config.ros2.model_copy(update={"topics": {"/fix": "gps"}})}
    )
    counts = import_bag(tmp_path / "bag", tmp_path / "recording.jsonl", config)
    assert counts["messages"] == {"/fix": len(fixes)} and len(fixes) == 29
    imported = [
        m
        for _, message in read_messages(tmp_path / "recording.jsonl")
        for m in to_measurements(message)
    ]
    for given, taken in zip(fixes, imported, strict=True):
        assert taken.stamp == pytest.approx(given.stamp, abs=1e-6)
        assert (taken.latitude_deg, taken.longitude_deg) == (
            given.latitude_deg,
            given.longitude_deg,
        )
        np.testing.assert_allclose(taken.covariance, given.covariance)
    estimator = run_recording(tmp_path / "recording.jsonl", config).estimator
    assert estimator.initialized and estimator.keyframe_time(0) == pytest.approx(fixes[0].stamp)
