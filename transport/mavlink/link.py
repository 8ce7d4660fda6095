"""Opening a MAVLink link or log with pymavlink, in MAVLink 2 (the ODOMETRY, HIGHRES_IMU and GPS
fields asv-slam uses are MAVLink 2 extensions; a MAVLink 2 endpoint reads MAVLink 1 too) and
the ardupilotmega dialect (OBSTACLE_DISTANCE_3D is ArduPilot's)."""

from __future__ import annotations

import os

from slam.errors import SlamError


class MavlinkError(SlamError):
    """A MAVLink link or log that cannot be opened."""


def mavutil():
    """pymavlink's mavutil with the MAVLink 2 ardupilotmega dialect selected."""
    # pymavlink picks the wire protocol from the environment when a dialect is set.
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil as module

    if module.current_dialect != "ardupilotmega" or not module.mavlink20():
        module.set_dialect("ardupilotmega")
    return module


def open_link(spec: str, system_id: int = 1, component_id: int = 1):
    """`udp:HOST:PORT` (listen: the autopilot sends to it), `udpout:HOST:PORT`, `tcp:HOST:PORT`,
    `serial:DEVICE,BAUD`, or a log file."""
    module = mavutil()
    ids = {"source_system": system_id, "source_component": component_id}
    try:
        if spec.startswith("serial:"):
            device, _, baud = spec[len("serial:") :].partition(",")
            return module.mavlink_connection(device, baud=int(baud or 57600), **ids)
        return module.mavlink_connection(spec, **ids)
    except (OSError, ValueError) as error:
        raise MavlinkError(f"cannot open MAVLink {spec!r}: {error}") from None
