"""`slam frontend gps|imu|docks|vessels`: each sensor front-end as its own process. Input from
files, line streams or raw data over Zenoh (`transport.wire.raw`); output to the daemon over
Zenoh or to a recording (`--record`)."""

from __future__ import annotations

import argparse
import contextlib
import json
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path

from frontends.gps import run_gps
from frontends.imu import ImuCsvParser, run_imu
from frontends.nmea import NmeaAssembler
from frontends.pose_aids import CloudHistory, ego_motion, sensor_attitude
from frontends.sources import open_source
from slam.errors import SlamError
from slam.measurements import FeatureArray
from transport.service.client import SlamClient
from transport.service.config import ServiceConfig
from transport.service.configfile import load_vessel
from transport.service.pacing import Pacer
from transport.wire.raw import RawFrame, RawSubscriber
from transport.wire.recording import RecordingWriter
from transport.wire.schema import (
    Message,
    PoseMsg,
    encode,
    from_measurement,
    from_measurements,
    key_for,
)


@contextlib.contextmanager
def _frontend_output(args: argparse.Namespace, config: ServiceConfig):
    """Where a front-end's messages go: a recording (`--record`) or the daemon over Zenoh.
    Yields (emit, client); client is None when recording."""
    if getattr(args, "record", None):
        with RecordingWriter(Path(args.record), config.vessel.name) as writer:
            yield (lambda message: writer.write(message, received=time.time())), None
        return
    with SlamClient(args.connect, config.daemon.prefix) as client:
        client.wait_alive(args.timeout)
        publishers: dict = {}

        def emit(message: Message) -> None:
            key = key_for(message)
            if key not in publishers:
                publishers[key] = client.input_publisher(key, message.schema_)
            publishers[key].put(encode(message))

        yield emit, client


def _stop_on_signals() -> threading.Event:
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    return stop


def _raw_frames(
    client: SlamClient | None, key: str, args: argparse.Namespace
) -> Iterator[RawFrame]:
    """Frames from `<prefix>/<key>` until a signal, `--idle-timeout` s without data, or
    `--max-frames`."""
    if client is None:
        raise SlamError("raw data over Zenoh needs a daemon connection, not --record")
    stop = _stop_on_signals()
    subscriber = RawSubscriber(client.session, f"{client.prefix}/{key}", keep=args.keep)
    # Declared once subscribed: a sensor driver (or a test) may wait on it before sending.
    token = client.session.liveliness().declare_token(
        f"{client.prefix}/frontends/{args.detector}/alive"
    )
    taken, idle_since = 0, time.monotonic()
    try:
        while not stop.is_set() and (args.max_frames is None or taken < args.max_frames):
            frame = subscriber.get(timeout=0.1)
            if frame is None:
                if args.idle_timeout and time.monotonic() - idle_since > args.idle_timeout:
                    return
                continue
            idle_since = time.monotonic()
            taken += 1
            yield frame
    finally:
        token.undeclare()
        subscriber.close()
        if subscriber.dropped or subscriber.errors:
            print(json.dumps({key: {"dropped": subscriber.dropped, "bad": subscriber.errors}}))


def _paced(pacer: Pacer, emit: Callable[[Message], None]) -> Callable:
    """A sink that sends each measurement once its stamp is due."""

    def send(measurement) -> None:
        pacer.wait(measurement.stamp)
        emit(from_measurement(measurement))

    return send


def gps_command(args: argparse.Namespace) -> None:
    config = load_vessel(args.config)
    assembler = NmeaAssembler(frame_id=config.gps.frame_id, uere=args.uere)
    lines = open_source(args.source, timeout=args.idle_timeout)
    pacer = Pacer(args.pace)
    with _frontend_output(args, config) as (emit, _):
        run_gps(lines, _paced(pacer, emit), assembler)
    print(json.dumps({"counts": dict(assembler.counts), "covariance": dict(assembler.sources)}))


def imu_command(args: argparse.Namespace) -> None:
    config = load_vessel(args.config)
    parser = ImuCsvParser(frame_id=config.imu.frame_id, attitude_rate=args.attitude_rate)
    lines = open_source(args.source, timeout=args.idle_timeout)
    pacer = Pacer(args.pace)
    with _frontend_output(args, config) as (emit, _):

        def send_samples(samples) -> None:
            pacer.wait(samples[-1].stamp)  # a batch leaves once its newest sample is due
            emit(from_measurements(samples))

        run_imu(lines, send_samples, _paced(pacer, emit), parser, batch=args.batch)
    print(json.dumps({"counts": dict(parser.counts)}))


def docks_command(args: argparse.Namespace) -> None:
    """Dock detector over `<stamp>.pcd` scans or clouds over Zenoh; features to the daemon or a
    recording. Over Zenoh each cloud is levelled with the daemon's latest attitude."""
    # open3d, OpenCV and onnxruntime load only in the front-end that uses them, not in every
    # process that builds this CLI (the daemon, its estimator process).
    from frontends.clouds import read_pcd_folder
    from frontends.docks import DockDetector, DockDetectorConfig

    config = load_vessel(args.config)
    detector = DockDetector(
        DockDetectorConfig(noise_sigma=args.noise_sigma, classifier_model=args.classifier)
    )
    frame_id = config.detectors[args.detector].frame_id
    mount = config.vessel.frames[frame_id].rotation_xyzw
    latest: deque[PoseMsg] = deque(maxlen=1)
    sent = 0
    with _frontend_output(args, config) as (emit, client):
        if args.zenoh_clouds:
            subscription = client.subscribe_pose(latest.append)
            scans = ((f.stamp, f.data) for f in _raw_frames(client, args.zenoh_clouds, args))
        else:
            subscription = None
            scans = read_pcd_folder(Path(args.clouds))
        for stamp, points in scans:
            pose = latest[-1].quaternion_xyzw if latest else None
            roll, pitch = sensor_attitude(pose, mount, (args.roll, args.pitch))
            features = tuple(detector.detect(points, roll, pitch))
            emit(from_measurement(FeatureArray(stamp, args.detector, frame_id, features)))
            sent += 1
        if subscription is not None:
            subscription.undeclare()
    print(json.dumps({"frames": sent}))


def _zenoh_images(client: SlamClient | None, args: argparse.Namespace, history: CloudHistory):
    """Images over Zenoh; clouds collected beside them. An image waits up to `--cloud-wait` s
    for a cloud captured after it, so the nearest cloud can come from either side."""
    if client is None:
        raise SlamError("raw data over Zenoh needs a daemon connection, not --record")
    clouds = RawSubscriber(client.session, f"{client.prefix}/{args.zenoh_clouds}", keep=20)
    try:
        for image in _raw_frames(client, args.zenoh_images, args):
            deadline = time.monotonic() + args.cloud_wait
            while True:
                frame = clouds.get(timeout=0.0)
                if frame is not None:
                    history.add(frame.stamp, frame.data)
                if frame is None and (history.newest >= image.stamp or time.monotonic() > deadline):
                    break
                if frame is None:
                    time.sleep(0.005)  # waiting on the LiDAR, with a deadline
            yield image.stamp, image.data
    finally:
        clouds.close()


def vessels_command(args: argparse.Namespace) -> None:
    """Camera detector over `<stamp>.png` images (or images over Zenoh) with the LiDAR cloud
    nearest in time, moved by the vessel's ego-motion from the daemon's pose."""
    import cv2

    from frontends.clouds import read_pcd_folder
    from frontends.vessels import (
        CameraCalibration,
        DepthFusion,
        VesselDetector,
        VesselDetectorConfig,
    )

    if bool(args.zenoh_images) != bool(args.zenoh_clouds) or (args.images and not args.clouds):
        raise SlamError("give --images with --clouds, or --zenoh-images with --zenoh-clouds")
    config = load_vessel(args.config)
    detector_config = VesselDetectorConfig(class_names=args.classes.split(","))
    detector = VesselDetector(args.model, detector_config)
    fusion = DepthFusion(CameraCalibration(), detector_config)
    frame_id = config.detectors[args.detector].frame_id
    mount = config.vessel.frames["lidar"].rotation_xyzw
    latest: deque[PoseMsg] = deque(maxlen=1)
    history = CloudHistory()
    sent = 0
    with _frontend_output(args, config) as (emit, client):
        subscription = client.subscribe_pose(latest.append)
        if args.zenoh_images:
            images = _zenoh_images(client, args, history)
        else:
            for stamp, points in read_pcd_folder(Path(args.clouds)):
                history.add(stamp, points)
            paths = sorted(Path(args.images).glob("*.png"), key=lambda p: float(p.stem))
            images = ((float(path.stem), cv2.imread(str(path))) for path in paths)
        for stamp, image in images:
            nearest = history.nearest(stamp)
            if nearest is None:
                continue
            pose = latest[-1] if latest else None
            motion = ego_motion(pose and pose.quaternion_xyzw, pose and pose.velocity, mount)
            features = fusion.fuse(detector.detect(image), nearest[1], stamp, nearest[0], motion)
            emit(from_measurement(FeatureArray(stamp, args.detector, frame_id, tuple(features))))
            sent += 1
        subscription.undeclare()
    print(json.dumps({"frames": sent}))


def _add_stream_options(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument(
        "--idle-timeout", type=float, help=f"s without {what} before the input counts as ended"
    )
    parser.add_argument("--max-frames", type=int, help="stop after this many (Zenoh input)")
    parser.add_argument(
        "--keep", type=int, default=2, help="newest frames held when the detector falls behind"
    )


def _line_source_parser(kinds, name: str, summary: str, add_client_options: Callable):
    """A front-end reading lines (NMEA, CSV) from a file, UDP, TCP or serial source."""
    parser = kinds.add_parser(name, help=summary)
    parser.add_argument(
        "--source",
        required=True,
        help="file:PATH, udp:PORT (10110 for NMEA), tcp:HOST:PORT or serial:DEVICE[:BAUD]",
    )
    parser.add_argument("--config", default="nautilus", help="vessel config (frames, prefix)")
    parser.add_argument("--record", help="write a recording here instead of publishing")
    parser.add_argument(
        "--idle-timeout", type=float, help="s without data before a stream counts as ended"
    )
    parser.add_argument(
        "--pace",
        type=float,
        default=0.0,
        help="play a file at its stamps' pace, this many times faster (default 0: at once)",
    )
    add_client_options(parser)
    return parser


def add_frontend_parsers(verbs, add_client_options: Callable) -> None:
    frontend = verbs.add_parser("frontend", help="run a sensor front-end")
    kinds = frontend.add_subparsers(dest="frontend", required=True)
    gps = _line_source_parser(kinds, "gps", "NMEA 0183 receiver -> GPS fixes", add_client_options)
    gps.add_argument("--uere", type=float, default=3.0, help="m, for the HDOP fallback")
    gps.set_defaults(run=gps_command)

    imu = _line_source_parser(
        kinds, "imu", "IMU CSV lines -> IMU sample batches (+ AHRS attitude)", add_client_options
    )
    imu.add_argument("--batch", type=int, default=10, help="samples per published message")
    imu.add_argument(
        "--attitude-rate", type=float, default=50.0, help="Hz, most AHRS orientations sent"
    )
    imu.set_defaults(run=imu_command)

    docks = kinds.add_parser("docks", help="LiDAR dock detector over PCD scans or Zenoh clouds")
    source = docks.add_mutually_exclusive_group(required=True)
    source.add_argument("--clouds", help="folder of <stamp>.pcd scans")
    source.add_argument("--zenoh-clouds", help="raw cloud key under the prefix, e.g. raw/lidar")
    docks.add_argument("--config", default="nautilus")
    docks.add_argument("--detector", default="lidar_docks", help="detector name in the config")
    docks.add_argument("--noise-sigma", type=float, default=0.05, help="m, LiDAR point noise")
    docks.add_argument("--classifier", help="ONNX dock classifier on the top view (see docs)")
    docks.add_argument("--roll", type=float, default=0.0, help="rad, sensor roll without a pose")
    docks.add_argument("--pitch", type=float, default=0.0, help="rad, sensor pitch")
    docks.add_argument("--record", help="write a recording here instead of publishing")
    _add_stream_options(docks, "clouds")
    add_client_options(docks)
    docks.set_defaults(run=docks_command)

    vessels = kinds.add_parser("vessels", help="camera vessel/buoy detector (ONNX YOLO + LiDAR)")
    vessels.add_argument("--model", required=True, help="YOLO exported to ONNX")
    images = vessels.add_mutually_exclusive_group(required=True)
    images.add_argument("--images", help="folder of <stamp>.png images (with --clouds)")
    images.add_argument("--zenoh-images", help="raw image key, e.g. raw/camera")
    vessels.add_argument("--clouds", help="folder of <stamp>.pcd LiDAR scans")
    vessels.add_argument("--zenoh-clouds", help="raw cloud key, e.g. raw/lidar")
    vessels.add_argument(
        "--cloud-wait", type=float, default=0.15, help="s an image waits for a later cloud"
    )
    vessels.add_argument("--classes", default="vessel,buoy", help="the model's class names")
    vessels.add_argument("--config", default="nautilus")
    vessels.add_argument("--detector", default="camera_objects")
    _add_stream_options(vessels, "images")
    add_client_options(vessels)
    vessels.set_defaults(run=vessels_command)
