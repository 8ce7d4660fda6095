"""The `slam` command. Each verb wraps a reusable function; errors become one line on stderr."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from slam.errors import SlamError
from slam.evaluation import reframe
from slam.geodesy import Datum, LocalFrame
from transport.cli.frontends import add_frontend_parsers
from transport.service.client import SlamClient
from transport.service.config import ServiceConfig
from transport.service.configfile import dump_toml, load_vessel
from transport.service.daemon import Daemon
from transport.service.logs import configure_logging, json_stderr
from transport.tools.bag_import import import_bag
from transport.tools.demo import run_demo
from transport.tools.mcap_export import export_mcap
from transport.tools.replay import replay
from transport.tools.simulate import load_scenario, scenario_names, simulate
from transport.wire import strict_json
from transport.wire.recording import read_header
from transport.wire.tum import read_tum

log = logging.getLogger("slam")


def _config_command(args: argparse.Namespace) -> None:
    config = ServiceConfig() if args.default else load_vessel(args.vessel)
    sys.stdout.write(dump_toml(config))


def _simulate_command(args: argparse.Namespace) -> None:
    scenario = load_scenario(args.scenario)
    vessel = load_vessel(args.vessel or scenario.vessel)
    run = simulate(scenario, vessel, Path(args.out))
    print(
        f"{scenario.name}: {len(run.measurements)} measurements, {scenario.duration:.0f} s "
        f"-> {args.out}"
    )


def _replay_command(args: argparse.Namespace) -> None:
    recording = Path(args.recording)
    config = load_vessel(args.config or read_header(recording)["vessel"])
    result = replay(recording, config, Path(args.out), not args.no_flush, args.at_fixes)
    timings = result.summary["timings"]
    print(
        f"{result.estimator.num_keyframes} keyframes, "
        f"{len(result.summary['refusals'])} refusals, "
        f"{timings['speed_vs_real_time']:.1f}x real time -> {args.out}"
    )


def _import_command(args: argparse.Namespace) -> None:
    source = Path(args.bag)
    if source.suffix.lower() in (".tlog", ".bin"):
        from transport.tools.mavlink_import import import_mavlink_log  # pymavlink: here only

        counts = import_mavlink_log(source, Path(args.out), load_vessel(args.config or "nautilus"))
    elif args.config is None:
        raise SlamError("a ROS bag needs --config: a vessel config with the [ros2] topic map")
    else:
        counts = import_bag(source, Path(args.out), load_vessel(args.config))
    print(strict_json.dumps(counts))


def _bridge_command(args: argparse.Namespace) -> None:
    from transport.mavlink.bridge import MavlinkBridge, open_bridge_link  # pymavlink: here only

    config = load_vessel(args.config)
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    link = open_bridge_link(args.connect, config)
    try:
        with SlamClient(args.daemon or ["tcp/127.0.0.1:7447"], args.prefix) as client:
            client.wait_alive(args.timeout)
            counts = MavlinkBridge(config, link, client).run(stop)
    finally:
        link.close()
    print(strict_json.dumps(counts))


def _export_command(args: argparse.Namespace) -> None:
    recording = Path(args.recording)
    config = load_vessel(args.config or read_header(recording)["vessel"])
    print(strict_json.dumps(export_mcap(recording, Path(args.out), config)))


def _demo_command(args: argparse.Namespace) -> None:
    out = Path(args.out or f"runs/{time.strftime('%Y%m%d-%H%M%S')}-{args.scenario}")
    run_demo(args.scenario, out, args.speed, args.foxglove)


def _render_command(args: argparse.Namespace) -> None:
    snapshot = json.loads(Path(args.map).read_text())
    truth_xy = truth_objects = None
    if args.truth:
        truth = json.loads(Path(args.truth).read_text())
        frames = LocalFrame(Datum(**truth["datum"])), LocalFrame(Datum(**snapshot["datum"]))
        truth_objects = [
            {**obj, "position": reframe(np.array([obj["position"]]), *frames)[0].tolist()}
            for obj in truth["objects"]
        ]
        tum = Path(args.truth).with_name("ground_truth.tum")
        if tum.exists():
            _, poses = read_tum(tum)
            positions = np.array([p.translation() for p in poses[::10]])
            truth_xy = reframe(positions, *frames)[:, :2]
    from transport.tools.render import render_map  # matplotlib: only for pictures

    written = render_map(snapshot, Path(args.out), truth_xy, truth_objects=truth_objects)
    print("wrote " + ", ".join(str(p) for p in written))


def _run_command(args: argparse.Namespace) -> None:
    config = load_vessel(args.config)
    if args.listen:
        config.zenoh.listen = [args.listen]
    if args.foxglove is not None:
        config.daemon.foxglove_port = args.foxglove
    if args.view_mcap:
        config.daemon.view_mcap = True
    daemon = Daemon(config, Path(args.data_dir) if args.data_dir else None)
    stop = threading.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        signal.signal(signum, lambda *_: stop.set())
    daemon.run(stop)


def _query_command(args: argparse.Namespace) -> None:
    with SlamClient(args.connect, args.prefix) as client:
        client.wait_alive(args.timeout)
        parameters = args.parameters or ""
        result = client.query(args.what, parameters, timeout=args.timeout)
    if args.json:
        print(strict_json.dumps(result, indent=2))
        return
    Console().print(_summary_table(args.what, result))


def _summary_table(what: str, result: dict) -> Table:
    table = Table(title=f"slam/{what}")
    table.add_column("field")
    table.add_column("value")
    pose = result if what == "pose" else result.get("pose")
    if isinstance(pose, dict) and "position" in pose:
        table.add_row("position (map, m)", ", ".join(f"{v:.2f}" for v in pose["position"]))
        sigma = [pose["covariance"][i][i] ** 0.5 for i in range(3)]
        table.add_row("sigma (m)", ", ".join(f"{v:.2f}" for v in sigma))
        if "wgs84" in pose:
            table.add_row(
                "WGS84",
                f"{pose['wgs84']['latitude_deg']:.7f}, {pose['wgs84']['longitude_deg']:.7f}",
            )
    for key, value in result.items():
        if key not in ("pose", "position", "covariance", "wgs84", "utm", "trajectory"):
            table.add_row(key, strict_json.dumps(value)[:120])
    return table


def _publish_command(args: argparse.Namespace) -> None:
    with SlamClient(args.connect, args.prefix) as client:
        client.wait_alive(args.timeout)
        before = client.received()
        sent = client.publish_recording(Path(args.recording), speed=args.speed)
        # Before the session closes: what is still in flight would be lost with it.
        delivered = client.wait_received(before + sent, args.timeout) - before
    print(f"published {sent} messages, {min(delivered, sent)} received by the daemon")
    if delivered < sent:
        raise SlamError(f"{sent - delivered} of {sent} messages not received by the daemon")


def _add_client_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--connect",
        action="append",
        default=None,
        help="daemon endpoint (default tcp/127.0.0.1:7447)",
    )
    parser.add_argument("--prefix", default="asv/nautilus")
    parser.add_argument("--timeout", type=float, default=10.0)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="slam", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument(
        "--log-format", choices=("text", "json"), default="text", help="json: one object a line"
    )
    verbs = parser.add_subparsers(dest="verb", required=True)
    _add_offline_parsers(verbs)
    add_frontend_parsers(verbs, _add_client_options)
    _add_service_parsers(verbs)
    return parser


def _add_offline_parsers(verbs) -> None:
    config = verbs.add_parser("config", help="print a vessel's effective config as TOML")
    which = config.add_mutually_exclusive_group(required=True)
    which.add_argument("--default", action="store_true", help="the built-in defaults")
    which.add_argument("--vessel", help="a vessel name from configs/vessels/ or a TOML path")
    config.set_defaults(run=_config_command)

    sim = verbs.add_parser("simulate", help="write a simulated scenario's recording and truth")
    sim.add_argument("scenario", help=f"one of {', '.join(scenario_names())} or a TOML path")
    sim.add_argument("--out", required=True)
    sim.add_argument("--vessel", help="override the scenario's vessel config")
    sim.set_defaults(run=_simulate_command)

    rep = verbs.add_parser("replay", help="run a recording through the estimator offline")
    rep.add_argument("recording")
    rep.add_argument("--out", required=True)
    rep.add_argument("--config", help="vessel config (default: the recording's vessel)")
    rep.add_argument(
        "--no-flush",
        action="store_true",
        help="stop where a live daemon would be (last lag seconds unprocessed)",
    )
    rep.add_argument(
        "--at-fixes",
        action="store_true",
        help="also write trajectory_at_fixes.tum: the smoothed trajectory at every used fix",
    )
    rep.set_defaults(run=_replay_command)

    bag = verbs.add_parser(
        "import",
        help="a ROS bag (rosbag2 sqlite3 or MCAP, ROS 1; by [ros2] topics), a MAVLink .tlog or "
        "an ArduPilot DataFlash .bin -> a recording",
    )
    bag.add_argument("bag", help="a rosbag2 folder, a ROS 1 .bag, a MAVLink .tlog or a .bin log")
    bag.add_argument("--out", required=True, help="the recording to write (.jsonl)")
    bag.add_argument(
        "--config",
        help="vessel config: a bag's needs the [ros2] topic map; an autopilot log's gives the "
        "frames (default nautilus)",
    )
    bag.set_defaults(run=_import_command)

    export = verbs.add_parser(
        "export", help="a recording and its estimate as MCAP (ROS 2 channels, for Foxglove)"
    )
    export.add_argument("recording")
    export.add_argument("--out", required=True, help="the .mcap file to write")
    export.add_argument("--config", help="vessel config (default: the recording's vessel)")
    export.set_defaults(run=_export_command)

    render = verbs.add_parser("render", help="draw a map.json to PNG and SVG")
    render.add_argument("map")
    render.add_argument("--out", required=True, help="output path (suffix replaced)")
    render.add_argument("--truth", help="ground_truth_map.json to overlay (and its .tum beside)")
    render.set_defaults(run=_render_command)


def _add_service_parsers(verbs) -> None:
    run = verbs.add_parser("run", help="the daemon: Zenoh in, estimator, Zenoh out")
    run.add_argument("--config", default="nautilus", help="vessel config name or TOML path")
    run.add_argument("--data-dir", help="recording and recovery folder (default from config)")
    run.add_argument("--listen", help="override the Zenoh listen endpoint")
    run.add_argument(
        "--foxglove",
        type=int,
        nargs="?",
        const=8765,
        metavar="PORT",
        help="serve the live view to Foxglove on ws://127.0.0.1:PORT (default 8765; 0: any)",
    )
    run.add_argument(
        "--view-mcap",
        action="store_true",
        help="record the live view's channels as MCAP in the data folder as the daemon runs",
    )
    run.set_defaults(run=_run_command)

    query = verbs.add_parser("query", help="query a running daemon like an autopilot would")
    query.add_argument("what", choices=["map", "pose", "obstacles", "graph", "status"])
    query.add_argument("--parameters", help="selector parameters, e.g. trajectory=true")
    query.add_argument("--json", action="store_true", help="print the raw JSON reply")
    _add_client_options(query)
    query.set_defaults(run=_query_command)

    publish = verbs.add_parser("publish", help="play a recording into a running daemon")
    publish.add_argument("recording")
    publish.add_argument("--speed", type=float, default=1.0, help="x real time; 0 = no pacing")
    _add_client_options(publish)
    publish.set_defaults(run=_publish_command)

    bridge = verbs.add_parser("bridge", help="bridge the daemon to an autopilot")
    kinds = bridge.add_subparsers(dest="bridge", required=True)
    mavlink = kinds.add_parser(
        "mavlink",
        help="MAVLink (ArduPilot, PX4): its GPS/IMU/attitude in, ODOMETRY and obstacles out",
    )
    mavlink.add_argument(
        "--connect",
        required=True,
        help="udp:HOST:PORT (listen: the autopilot sends here), udpout:HOST:PORT, tcp:HOST:PORT "
        "or serial:DEVICE,BAUD",
    )
    mavlink.add_argument("--config", default="nautilus", help="vessel config ([mavlink], frames)")
    mavlink.add_argument(
        "--daemon", action="append", help="daemon endpoint (default tcp/127.0.0.1:7447)"
    )
    mavlink.add_argument("--prefix", default="asv/nautilus")
    mavlink.add_argument("--timeout", type=float, default=10.0, help="s to wait for the daemon")
    mavlink.set_defaults(run=_bridge_command)

    demo = verbs.add_parser("demo", help="simulate a harbor scenario, estimate, report")
    demo.add_argument("--scenario", default="thesis-moving-ship")
    demo.add_argument("--out", help="results folder (default: runs/<timestamp>-<scenario>)")
    demo.add_argument("--speed", type=float, default=20.0, help="x real time")
    demo.add_argument(
        "--foxglove",
        type=int,
        nargs="?",
        const=8765,
        metavar="PORT",
        help="watch it in Foxglove: the daemon serves the live view on ws://127.0.0.1:PORT",
    )
    demo.set_defaults(run=_demo_command)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "connect", "absent") is None:
        args.connect = ["tcp/127.0.0.1:7447"]
    json_lines = args.log_format == "json"
    if json_lines:
        json_stderr()
    configure_logging(logging.DEBUG if args.verbose else logging.WARNING, json_lines)
    try:
        args.run(args)
    except SlamError as error:
        _fail(f"slam: error: {error}", json_lines)
        return 2
    except KeyboardInterrupt:
        return 130
    except Exception as error:  # a bug: one line for the user, the traceback in the log
        log.debug("internal error", exc_info=error)
        _fail(
            f"slam: internal error: {type(error).__name__}: {error} (-v for the traceback)",
            json_lines,
        )
        return 3
    return 0


def _fail(line: str, json_lines: bool) -> None:
    """The one line an error becomes (a JSON record with --log-format json)."""
    if json_lines:
        log.error(line)
    else:
        print(line, file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
