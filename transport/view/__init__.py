"""The live view: the map, pose and diagnostics served to Foxglove over its WebSocket."""
