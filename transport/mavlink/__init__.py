"""MAVLink (pymavlink): the autopilot's own sensors in, the map's pose and obstacles out, and its
telemetry logs imported as recordings. docs/mavlink.md."""
