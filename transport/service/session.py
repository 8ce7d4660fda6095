"""Zenoh configuration, built in one place for the daemon and for clients."""

from __future__ import annotations

import json
import socket

import zenoh

from transport.service.config import ZenohConfig


def session_config(config: ZenohConfig) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(config.mode))
    conf.insert_json5("listen/endpoints", json.dumps(config.listen))
    conf.insert_json5("connect/endpoints", json.dumps(config.connect))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(config.multicast_scouting))
    for path, value in config.settings.items():
        conf.insert_json5(path, json.dumps(value))
    return conf


CLIENT_CONNECT_TIMEOUT_MS = 30_000


def client_config(connect: list[str], settings: dict | None = None) -> zenoh.Config:
    """A Zenoh client of the daemon's endpoints. Client, not peer: the daemon's peer routes
    between its clients (a sensor driver's raw clouds reach a detector front-end, a front-end's
    liveliness token reaches a test), while peers connected to it only talk to it."""
    # A client needs its router at open: keep trying for a while, the daemon may be starting.
    settings = {"connect/timeout_ms": CLIENT_CONNECT_TIMEOUT_MS, **(settings or {})}
    config = ZenohConfig(mode="client", listen=[], connect=connect, settings=settings)
    return session_config(config)


JSON = "application/json"


def json_encoding(schema: str) -> zenoh.Encoding:
    return zenoh.Encoding.APPLICATION_JSON.with_schema(schema)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on `host` now. Another process may take it before the daemon binds it:
    whoever starts a daemon on it retries on a fresh port when it fails to come up."""
    with socket.socket() as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]
