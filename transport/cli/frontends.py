"""`slam frontend gps|imu|docks|vessels`: the arguments of each sensor front-end, parsed into a
call of its job in `transport.tools.frontend_jobs`; the job's counts printed as one JSON line."""

from __future__ import annotations

import argparse
import datetime as dt
from collections.abc import Callable
from pathlib import Path

from slam.errors import SlamError
from transport.service.configfile import load_vessel
from transport.tools.frontend_jobs import (
    CameraInput,
    LineInput,
    Output,
    RawStream,
    ais_frontend,
    dock_frontend,
    gps_frontend,
    imu_frontend,
    vessel_frontend,
)
from transport.wire import strict_json


def _output(args: argparse.Namespace) -> Output:
    record = getattr(args, "record", None)
    return Output(Path(record) if record else None, tuple(args.connect), args.timeout)


def _lines(args: argparse.Namespace) -> LineInput:
    return LineInput(args.source, args.idle_timeout, args.pace)


def _stream(args: argparse.Namespace, key: str) -> RawStream:
    return RawStream(key, args.keep, args.max_frames, args.idle_timeout)


def _ros_stream(args: argparse.Namespace, config, topic: str, type_name: str) -> RawStream:
    """A ROS 2 driver's topic, on its key by the config's `ros2.keys` convention."""
    from transport.ros2.messages import key_of

    key = key_of(config, topic, type_name)
    frames = tuple(config.ros2.frames.items())
    return RawStream(key, args.keep, args.max_frames, args.idle_timeout, type_name, frames)


def _clouds(args: argparse.Namespace, config) -> RawStream | None:
    """The cloud stream of --zenoh-clouds or --ros-clouds, if either is given."""
    from transport.ros2.sensors import CLOUD_TYPE

    if args.ros_clouds:
        return _ros_stream(args, config, args.ros_clouds, CLOUD_TYPE)
    return _stream(args, args.zenoh_clouds) if args.zenoh_clouds else None


def gps_command(args: argparse.Namespace) -> None:
    config, lines, output = load_vessel(args.config), _lines(args), _output(args)
    counts = gps_frontend(
        config, lines, output, args.uere, args.date, args.declination, args.pashr_attitude
    )
    print(strict_json.dumps(counts))


def ais_command(args: argparse.Namespace) -> None:
    config = load_vessel(args.config)
    print(strict_json.dumps(ais_frontend(config, _lines(args), _output(args))))


def imu_command(args: argparse.Namespace) -> None:
    config = load_vessel(args.config)
    counts = imu_frontend(config, _lines(args), _output(args), args.batch, args.attitude_rate)
    print(strict_json.dumps(counts))


def docks_command(args: argparse.Namespace) -> None:
    from frontends.docks import DockDetectorConfig  # open3d: only in this front-end

    config = load_vessel(args.config)
    clouds = _clouds(args, config) or Path(args.clouds)
    from frontends.dock_model import SHIPPED_MODEL

    model = str(SHIPPED_MODEL) if args.learned else args.model
    detector = DockDetectorConfig(noise_sigma=args.noise_sigma, model=model)
    fallback = (args.roll, args.pitch)
    counts = dock_frontend(config, clouds, _output(args), args.detector, detector, fallback)
    print(strict_json.dumps(counts))


def vessels_command(args: argparse.Namespace) -> None:
    from frontends.vessels import VesselDetectorConfig  # onnxruntime: only in this front-end
    from transport.ros2.sensors import image_type

    config = load_vessel(args.config)
    clouds = _clouds(args, config)
    if args.ros_images:
        images = _ros_stream(args, config, args.ros_images, image_type(args.ros_images))
    else:
        images = _stream(args, args.zenoh_images) if args.zenoh_images else None
    if images and clouds:
        camera = CameraInput(images, clouds, args.cloud_wait)
    elif args.images and args.clouds:
        camera = CameraInput(Path(args.images), Path(args.clouds))
    else:
        raise SlamError(
            "give --images with --clouds, or a stream of each: --zenoh-images or --ros-images "
            "with --zenoh-clouds or --ros-clouds"
        )
    detector = VesselDetectorConfig(class_names=args.classes.split(","))
    counts = vessel_frontend(config, camera, _output(args), args.model, args.detector, detector)
    print(strict_json.dumps(counts))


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
    gps.add_argument(
        "--date",
        type=dt.date.fromisoformat,
        help="YYYY-MM-DD (UTC) of a log without RMC or ZDA (default: the host's)",
    )
    gps.add_argument(
        "--declination",
        type=float,
        help="deg east, for a compass (HDG) without variation (default: WMM2025)",
    )
    gps.add_argument(
        "--pashr-attitude",
        action="store_true",
        help="also send PASHR's roll, pitch and heading as the attitude of the config's "
        "attitude frame (an INS in the receiver; default: PASHR gives the heading only)",
    )
    gps.set_defaults(run=gps_command)

    ais = _line_source_parser(
        kinds, "ais", "AIS receiver (!AIVDM) -> AIS target reports", add_client_options
    )
    ais.set_defaults(run=ais_command)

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
    source.add_argument("--ros-clouds", help="ROS 2 sensor_msgs/PointCloud2 topic, e.g. /points")
    docks.add_argument("--config", default="nautilus")
    docks.add_argument("--detector", default="lidar_docks", help="detector name in the config")
    docks.add_argument("--noise-sigma", type=float, default=0.05, help="m, LiDAR point noise")
    model = docks.add_mutually_exclusive_group()
    model.add_argument("--model", help="an ONNX dock model in place of the geometric rules")
    model.add_argument(
        "--learned", action="store_true", help="the dock model shipped with asv-slam (see docs)"
    )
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
    images.add_argument(
        "--ros-images",
        help="ROS 2 sensor_msgs/Image topic (CompressedImage when it ends in /compressed)",
    )
    clouds = vessels.add_mutually_exclusive_group()
    clouds.add_argument("--clouds", help="folder of <stamp>.pcd LiDAR scans")
    clouds.add_argument("--zenoh-clouds", help="raw cloud key, e.g. raw/lidar")
    clouds.add_argument("--ros-clouds", help="ROS 2 sensor_msgs/PointCloud2 topic")
    vessels.add_argument(
        "--cloud-wait", type=float, default=0.15, help="s an image waits for a later cloud"
    )
    vessels.add_argument("--classes", default="vessel,buoy", help="the model's class names")
    vessels.add_argument("--config", default="nautilus")
    vessels.add_argument("--detector", default="camera_objects")
    _add_stream_options(vessels, "images")
    add_client_options(vessels)
    vessels.set_defaults(run=vessels_command)
