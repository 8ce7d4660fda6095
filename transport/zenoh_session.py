"""Zenoh configuration, built in one place for the daemon and for clients."""

from __future__ import annotations

import json

import zenoh

from slam.config import ZenohConfig


def session_config(config: ZenohConfig) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(config.mode))
    conf.insert_json5("listen/endpoints", json.dumps(config.listen))
    conf.insert_json5("connect/endpoints", json.dumps(config.connect))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(config.multicast_scouting))
    for path, value in config.settings.items():
        conf.insert_json5(path, json.dumps(value))
    return conf


def client_config(connect: list[str], settings: dict | None = None) -> zenoh.Config:
    """A peer that listens nowhere and connects to the daemon's endpoints."""
    return session_config(ZenohConfig(listen=[], connect=connect, settings=settings or {}))


JSON = "application/json"


def json_encoding(schema: str) -> zenoh.Encoding:
    return zenoh.Encoding.APPLICATION_JSON.with_schema(schema)
